"""Throughput benchmark: PointNav env frames/s per view and batch size, and end-to-end training
frames/s of the grid expert (PPO), DirectPix (PPO on pixels) and GridToPix (DAgger), with
compile time and memory, on whatever device JAX sees; the other registered tasks' env frames/s
per view (``--sections tasks``) and the profile of their routines' training updates
(``--sections task-profile``).

    python experiments/bench.py                       # the paper world, GPU-sized batches
    python experiments/bench.py --quick               # a small CPU-sized version
    python experiments/bench.py --sections env --batch-sizes 1024 4096
    python experiments/bench.py --sections cost       # FLOPs per env step, nothing run
    python experiments/bench.py --sections task-profile --tasks furnmove --task-preset cpu

Writes ``results/bench/<device>.json`` and ``results/bench/<device>.md`` (the markdown is
:mod:`bench_report`'s rendering of the JSON). Every time is the median of ``--repeats`` calls
of a compiled function after one warm-up call; compile times (lowering + compiling) are
reported apart.

Training is timed through the trainer itself (:class:`g2p_jax.routines.Trainer`): ``train``
times its jitted chunk of updates, ``profile`` each piece of an update (the trainer's
``collect``, ``learn`` and one gradient of its ``loss_fn``) compiled and timed on its own
beside the whole update, and ``cost`` lowers the same pieces for XLA's FLOP counts.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import platform
import re
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from bench_report import brief, markdown  # beside this script

from g2p_envs.core import Env, RewardStructure, wrap_for_training
from g2p_envs.pointnav import PointNav
from g2p_jax.experiment import device_name
from g2p_jax.networks import CONV_IMPLS, NetConfig, init_params, make_policy
from g2p_jax.parallel import make_mesh
from g2p_jax.rollout import oracle_teacher, policy_teacher
from g2p_jax.routines import NEEDS_TEACHER, TrainConfig, Trainer, TrainState
from g2p_jax.tasks import TaskSpec
from g2p_tasks import TASKS
from g2p_tasks.pointnav import TrainPreset

# PointNav's declaration: its worlds, learner presets, routines and configs.
POINTNAV = TASKS["pointnav"]
# The reward structure every training benchmark runs (its cost is the same for all).
REWARD = POINTNAV.reward_structures["terminal"]


def device_slug() -> str:
    """A file-name-safe name of the first device, e.g. ``gpu-nvidia-h100-80gb-hbm3``."""
    dev = jax.devices()[0]
    name = "cpu" if dev.platform == "cpu" else f"{dev.platform}-{dev.device_kind}"
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def peak_bytes() -> int | None:
    """Peak bytes in use on device 0 since the process started (None where not reported)."""
    stats = jax.devices()[0].memory_stats()
    return None if not stats else stats.get("peak_bytes_in_use")


def compiled_bytes(compiled: Any) -> int | None:
    """Arguments + outputs + temporaries of one compiled executable (XLA's own estimate)."""
    try:
        m = compiled.memory_analysis()
        return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes)
    except Exception:  # not every backend reports it
        return None


def xla_cost(lowered: Any) -> dict:
    """XLA's FLOP and memory-traffic counts of one lowered (not yet optimised) computation:
    ``{"flops", "bytes_accessed"}`` (empty where the backend gives none).

    The unoptimised HLO is counted, not the compiled executable, because a GPU executable hands
    its convolutions and matmuls to cuDNN and cuBLAS as custom calls, which XLA's cost analysis
    counts as nothing (on an H100 the expert's compiled update counted 1% of its FLOPs). Bytes are
    therefore traffic before fusion, an upper bound. XLA counts a ``while`` body (every
    ``lax.scan``) once, not once per trip, so only loop-free functions give whole counts."""
    try:
        cost = lowered.cost_analysis()
    except Exception:  # not every backend reports it
        return {}
    if isinstance(cost, (list, tuple)):  # older jax: one dict per computation
        cost = cost[0] if cost else {}
    if not cost or "flops" not in cost:
        return {}
    return {"flops": float(cost["flops"]), "bytes_accessed": float(cost.get("bytes accessed", 0))}


def measure(fn: Callable, args: tuple, repeats: int) -> tuple[dict, Any]:
    """Compile ``fn`` (a jitted function) on ``args``, run it once to warm up, then
    ``repeats`` times. Returns ``(timing, output of the last call)``; timing holds seconds
    (``median_s``, ``times_s``), ``compile_s`` (lowering + compiling), XLA's memory estimate
    ``compiled_bytes`` and :func:`xla_cost`'s counts."""
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    out = compiled(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = compiled(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t)
    timing = {
        "median_s": statistics.median(times),
        "times_s": times,
        "compile_s": compile_s,
        "compiled_bytes": compiled_bytes(compiled),
        **xla_cost(lowered),
    }
    return timing, out


def time_call(fn: Callable, args: tuple, repeats: int) -> dict:
    """:func:`measure`'s timing of ``fn`` on ``args``, without the output."""
    return measure(fn, args, repeats)[0]


# ------------------------------------------------------------------------------------------------
def bench_env(task: Env, view: str | None, batch: int, steps: int, repeats: int,
              structure: RewardStructure = REWARD) -> dict:
    """Frames/s of ``batch`` auto-resetting envs doing step + ``view`` (None: the step alone)
    for ``steps`` steps with uniformly random actions, all inside one jitted ``lax.scan``."""
    env = wrap_for_training(task, structure)
    params = task.default_params
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    look = jax.vmap(env.view, in_axes=(None, 0, None))

    def run(key):
        keys = jax.random.split(key, batch)
        state, _ = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(carry, key):
            state, acc = carry
            k_act, k_step = jax.random.split(key)
            action = jax.random.randint(k_act, (batch, env.num_agents), 0, env.num_actions)
            state, ts = step(jax.random.split(k_step, batch), state, action, params)
            obs = look(view, state, params) if view is not None else {}
            # Consume every observation leaf so that nothing is dead code.
            acc = acc + sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(obs))
            return (state, acc + ts.reward.sum()), None

        (_, acc), _ = jax.lax.scan(body, (state, jnp.zeros(())), jax.random.split(key, steps))
        return acc

    # The reset is outside the timed loop in spirit; it is one step of ``steps`` and is included.
    res = time_call(jax.jit(run), (jax.random.key(0),), repeats)
    res["frames_per_s"] = batch * steps / res["median_s"]
    return res


def bench_mpe(batch: int, steps: int, repeats: int, num_predators: int = 3) -> dict:
    """Env steps/s of our MJX predator-prey against JaxMARL's MPE_simple_tag_v3 (pure JAX),
    same batch, same uniform random actions for every agent (our prey made random too), both
    stepping without rendering inside one jitted ``lax.scan``."""
    import jaxmarl  # a test-only dependency (dev extra)

    from g2p_envs.predator_prey import PredatorPrey, PredatorPreyConfig

    ours = PredatorPrey(PredatorPreyConfig(num_predators=num_predators, prey_policy="random"))
    theirs = jaxmarl.make("MPE_simple_tag_v3", num_adversaries=num_predators,
                          num_good_agents=ours.num_prey)
    params = ours.default_params
    n_all = ours.cfg.num_agents_total

    def run_ours(key):
        state, _ = jax.vmap(ours.reset, in_axes=(0, None))(jax.random.split(key, batch), params)

        def body(state, key):
            action = jax.random.randint(key, (batch, num_predators), 0, 5)
            state, ts = jax.vmap(ours.step, in_axes=(0, 0, 0, None))(
                jax.random.split(key, batch), state, action, params)
            return state, ts.reward_parts.success.sum()

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1].sum()

    def run_theirs(key):
        _, state = jax.vmap(theirs.reset)(jax.random.split(key, batch))

        def body(state, key):
            action = jax.random.randint(key, (batch, n_all), 0, 5)
            acts = {a: action[:, i] for i, a in enumerate(theirs.agents)}
            _, state, reward, _, _ = jax.vmap(theirs.step_env)(
                jax.random.split(key, batch), state, acts)
            return state, reward[theirs.adversaries[0]].sum()

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1].sum()

    res_ours = time_call(jax.jit(run_ours), (jax.random.key(0),), repeats)
    res_theirs = time_call(jax.jit(run_theirs), (jax.random.key(0),), repeats)
    ours_fps = batch * steps / res_ours["median_s"]
    theirs_fps = batch * steps / res_theirs["median_s"]
    return {"ours_steps_per_s": ours_fps, "jaxmarl_steps_per_s": theirs_fps,
            "ratio": ours_fps / theirs_fps, "ours": res_ours, "jaxmarl": res_theirs}


def train_setup(task: PointNav, routine: str, preset: TrainPreset, num_envs: int,
                updates: int, devices: int = 1, compute_dtype: str = "float32",
                conv_impl: str = "auto"
                ) -> tuple[TrainConfig, Trainer, TrainState, Any, Any]:
    """``(config, trainer, state, env_params, teacher_params)`` for timing ``updates`` updates
    of ``routine`` (one of PointNav's routines) with ``num_envs`` environments split over
    ``devices`` local devices. A policy teacher is a randomly initialised grid network of the
    preset's sizes: its cost, not its skill, is what is measured."""
    env = wrap_for_training(task, REWARD)
    params = task.default_params
    preset = dataclasses.replace(preset, num_envs=num_envs, expert_num_envs=None)
    cfg = POINTNAV.train_config(routine, preset, None, 0)
    cfg = dataclasses.replace(cfg, net=dataclasses.replace(cfg.net, compute_dtype=compute_dtype,
                                                           conv_impl=conv_impl))
    steps_per_update = cfg.num_envs * cfg.rollout_len
    cfg = dataclasses.replace(cfg, total_steps=steps_per_update * updates * cfg.num_chunks,
                              shuffle_groups=devices)
    teacher_net = dataclasses.replace(POINTNAV.net_config("grid", preset), conv_impl=conv_impl)
    return (cfg, *make_trainer(cfg, env, params, teacher_net, devices))


def make_trainer(cfg: TrainConfig, env: Env, params: Any, teacher_net: NetConfig,
                 devices: int = 1) -> tuple[Trainer, TrainState, Any, Any]:
    """``(trainer, state, env_params, teacher_params)`` of ``cfg`` on ``env``: the env's oracle
    for a routine that imitates it, else for one that imitates a policy a randomly initialised
    grid network of ``teacher_net`` (its cost, not its skill, is what is measured)."""
    teacher, teacher_params = None, None
    if cfg.routine in NEEDS_TEACHER and cfg.teacher == "oracle":
        teacher = oracle_teacher(env, joint=cfg.net.joint)
    elif cfg.routine in NEEDS_TEACHER:
        net = make_policy(teacher_net)
        teacher_params = init_params(net, jax.random.key(1), env.observation_spec("grid", params))
        teacher = policy_teacher(env, "grid", net, teacher_params)
    trainer = Trainer(cfg, env, teacher, mesh=make_mesh(devices) if devices > 1 else None)
    state = trainer.init(jax.random.key(0), params)
    return trainer, state, trainer.replicate(params), trainer.replicate(teacher_params)


def bench_task_profile(spec: TaskSpec, settings: dict, routine: str, updates: int,
                       repeats: int, num_envs: int | None = None) -> dict:
    """:func:`profile_update` of the first phase of ``spec``'s routine ``routine`` with the
    learner preset of ``settings["preset"]`` (``num_envs`` environments, default the preset's),
    on the task built from ``settings``: where a training update's time goes for that task.

    Adds ``step_s`` and ``step_view_s``: :func:`bench_env`'s seconds for the update's B envs
    and T rollout steps, the env step alone and the step with the routine's view, the env's
    part of ``collect_s`` measured apart."""
    task = spec.build_env(settings)
    structure = spec.reward_structures[settings["reward"]]
    env = wrap_for_training(task, structure)
    cfg = spec.config(settings["preset"], routine, None, 0, settings["reward"])
    if num_envs:
        cfg = dataclasses.replace(cfg, num_envs=num_envs)
    cfg = dataclasses.replace(
        cfg, total_steps=cfg.num_envs * cfg.rollout_len * updates * cfg.num_chunks)
    teacher_net = spec.config(settings["preset"], spec.teacher_routine, None, 0,
                              settings["reward"]).net
    trainer, state, env_params, teacher_params = make_trainer(cfg, env, task.default_params,
                                                              teacher_net)
    row = {"view": cfg.view, "compute_dtype": cfg.net.compute_dtype,
           **profile_update(trainer, state, env_params, teacher_params, repeats)}
    # The env's share of the rollout: the same B envs and T steps with random actions, the
    # step alone (for the MJX tasks, the physics with the game's rules) and the step with the
    # routine's view, each its own jitted scan, as bench_env times them.
    for key, view in (("step", None), ("step_view", cfg.view)):
        timed = bench_env(task, view, cfg.num_envs, cfg.rollout_len, repeats, structure)
        row[f"{key}_s"] = timed["median_s"]
        row["pieces"][key] = timed
    return row


def bench_train(task: PointNav, routine: str, preset: TrainPreset, num_envs: int,
                updates: int, repeats: int, devices: int = 1, compute_dtype: str = "float32",
                conv_impl: str = "auto") -> dict:
    """Environment frames/s of ``updates`` training updates of ``routine`` (the trainer's own
    jitted chunk) with ``num_envs`` environments split over ``devices`` local devices."""
    cfg, trainer, state, params, teacher_params = train_setup(
        task, routine, preset, num_envs, updates, devices, compute_dtype, conv_impl)
    res = time_call(trainer.chunk(0), (state, params, teacher_params), repeats)
    res["frames_per_s"] = cfg.updates_per_chunk * cfg.steps_per_update / res["median_s"]
    res["num_envs"] = cfg.num_envs
    res["rollout_len"] = cfg.rollout_len
    res["updates"] = cfg.updates_per_chunk
    res["view"] = cfg.view
    return res


# ------------------------------------------------------------------------------------------------
# The pieces of one update are the trainer's own methods, each under its own jax.jit, so that the
# bench times what training runs and each piece compiles and runs alone.

def update_pieces(trainer: Trainer, chunk_index: int = 0) -> dict[str, Callable]:
    """The pieces of one update of the phase of chunk ``chunk_index``, each a jitted call of
    ``trainer``'s own code (B envs, R policy rows, T = ``rollout_len``):

    - ``update(state, env_params, teacher_params) -> (state, metrics)``: the trainer's jitted
      chunk (:meth:`Trainer.chunk`), ``updates_per_chunk`` whole updates;
    - ``collect(state, env_params, teacher_params) -> (runner, batch, info)``:
      :meth:`Trainer.collect`, the rollout of T steps and its batch;
    - ``learn(state, batch, info) -> (params, opt_state, aux)``: :meth:`Trainer.learn`, every
      epoch of minibatch SGD on that batch;
    - ``grad(params, minibatch, clip) -> ((loss, aux), grads)``: one minibatch gradient of
      :meth:`Trainer.loss_fn` (``clip`` f32[], the ratio clip of ``info``);
    - ``forward(params, obs rows [R, ...], carry, start bool[R]) -> (carry, pi, value)``: one
      policy step, :meth:`Trainer.apply`;
    - ``teacher((teacher_params, env_params), env_state [B, ...], carry, start bool[R]) ->
      (carry, pi)``: one teacher action (phases that imitate only).
    """
    kind, start, length = trainer.config.phase_of_chunk(chunk_index)

    def collect(state, env_params, teacher_params):
        return trainer.collect(kind, state, env_params, teacher_params, start, length)

    def learn(state, batch, info):
        return trainer.learn(kind, state, batch, info)

    def grad(params, minibatch, clip):
        return jax.value_and_grad(trainer.loss_fn(kind, clip), has_aux=True)(params, minibatch)

    pieces = {"update": trainer.chunk(chunk_index), "collect": jax.jit(collect),
              "learn": jax.jit(learn), "grad": jax.jit(grad), "forward": jax.jit(trainer.apply)}
    if kind == "il":
        pieces["teacher"] = jax.jit(trainer.teacher.act)
    return pieces


def sgd_shape(trainer: Trainer, chunk_index: int = 0) -> tuple[int, int]:
    """``(epochs, minibatches)`` of the SGD of one update in chunk ``chunk_index``'s phase
    (:meth:`Trainer.sgd_shape`)."""
    return trainer.sgd_shape(trainer.config.phase_of_chunk(chunk_index)[0])


def first_minibatch(batch: Any, num_minibatches: int) -> Any:
    """The first ``n / num_minibatches`` sequences of ``batch = (carry0, seqs)`` (carry0 leaves
    ``[n, ...]``, seqs leaves time-major ``[T, n, ...]``): a minibatch of the size that
    :func:`g2p_jax.optim.sgd_epochs` takes every gradient on."""
    carry0, seqs = batch
    size = jax.tree.leaves(carry0)[0].shape[0] // num_minibatches
    return (jax.tree.map(lambda x: x[:size], carry0),
            jax.tree.map(lambda x: x[:, :size], seqs))


def update_cost(trainer: Trainer, state: Any, env_params: Any, teacher_params: Any,
                chunk_index: int = 0, pieces: dict[str, Callable] | None = None) -> dict:
    """XLA's counts (:func:`xla_cost`) of the loop-free pieces of one update, lowered on
    abstract arguments (nothing is run, the rollout included): ``{"forward", "teacher",
    "grad"}`` (``teacher`` empty where the phase does not imitate) and ``grads_per_update``.
    An update runs the forward and the teacher ``rollout_len`` times and the gradient
    ``grads_per_update`` times. ``pieces``: :func:`update_pieces` of the same trainer and
    chunk, if already built (their traces are reused)."""
    pieces = pieces or update_pieces(trainer, chunk_index)
    epochs, minibatches = sgd_shape(trainer, chunk_index)
    _, batch, info = jax.eval_shape(pieces["collect"], state, env_params, teacher_params)
    minibatch = jax.eval_shape(lambda b: first_minibatch(b, minibatches), batch)
    runner = state.runner
    obs = jax.eval_shape(trainer.observe, runner.env_state, env_params)
    start = jax.eval_shape(trainer.rows.start, runner.start)
    cost = {
        "forward": xla_cost(pieces["forward"].lower(state.params, obs, runner.carry, start)),
        "grad": xla_cost(pieces["grad"].lower(state.params, minibatch, info["clip"])),
        "teacher": {},
        "grads_per_update": epochs * minibatches,
    }
    if "teacher" in pieces:
        cost["teacher"] = xla_cost(pieces["teacher"].lower(
            (teacher_params, env_params), runner.env_state, runner.teacher_carry, start))
    return cost


def profile_update(trainer: Trainer, state: Any, env_params: Any, teacher_params: Any,
                   repeats: int, chunk_index: int = 0,
                   pieces: dict[str, Callable] | None = None) -> dict:
    """Each piece of one update (:func:`update_pieces`) compiled and timed on its own, each a
    median of ``repeats`` calls after a warm-up: the whole update (``update_s``, the trainer's
    chunk divided by its updates), ``collect_s``, ``learn_s`` (on the batch that collect
    returned) and one minibatch gradient ``grad_s``. No time is derived from another: the
    pieces are compiled apart, so ``collect_s + learn_s`` need not be ``update_s``.

    With XLA's counts (:func:`update_cost`, none for an encoder that runs in chunks, whose loop
    XLA counts once) it adds FLOPs per env step and the FLOP/s and bytes/s each phase achieved.
    The row's ``pieces`` keeps each timing in full (:func:`measure`'s dict).

    ``pieces`` (:func:`update_pieces` of this trainer and chunk) may be passed to profile one
    trainer on several inputs of the same shapes: each piece is then compiled once.
    """
    cfg = trainer.config
    pieces = pieces or update_pieces(trainer, chunk_index)
    args = (state, env_params, teacher_params)
    whole = time_call(pieces["update"], args, repeats)
    collect, (_, batch, info) = measure(pieces["collect"], args, repeats)
    learn = time_call(pieces["learn"], (state, batch, info), repeats)
    _, minibatches = sgd_shape(trainer, chunk_index)
    grad = time_call(pieces["grad"], (state.params, first_minibatch(batch, minibatches),
                                      info["clip"]), repeats)
    update_s = whole["median_s"] / cfg.updates_per_chunk
    cost = update_cost(trainer, state, env_params, teacher_params, chunk_index, pieces)
    grads_per_update = cost["grads_per_update"]
    out = {
        "num_envs": cfg.num_envs, "rollout_len": cfg.rollout_len,
        "frames_per_s": cfg.steps_per_update / update_s, "compile_s": whole["compile_s"],
        "compiled_bytes": whole["compiled_bytes"], "update_s": update_s,
        "collect_s": collect["median_s"], "learn_s": learn["median_s"],
        "grad_s": grad["median_s"], "grads_per_update": grads_per_update,
        "encode_chunks": cfg.net.encode_chunks,
        "pieces": {"update": whole, "collect": collect, "learn": learn, "grad": grad},
    }
    fwd, teach, g = cost["forward"], cost["teacher"], cost["grad"]
    if "flops" in fwd and "flops" in g and cfg.net.encode_chunks == 1:
        rollout_flops = (fwd["flops"] + teach.get("flops", 0.0)) * cfg.rollout_len
        sgd_flops = g["flops"] * grads_per_update
        out.update(
            flops_per_step=(rollout_flops + sgd_flops) / cfg.steps_per_update,
            rollout_tflops=rollout_flops / collect["median_s"] / 1e12,
            grad_tflops=g["flops"] / grad["median_s"] / 1e12,
            grad_tb_per_s=g["bytes_accessed"] / grad["median_s"] / 1e12,
            grad_flops_per_byte=g["flops"] / max(g["bytes_accessed"], 1.0),
            update_tflops=(rollout_flops + sgd_flops) / update_s / 1e12,
            flops_from="hlo",
        )
    return out


def bench_profile(task: PointNav, routine: str, preset: TrainPreset, num_envs: int,
                  updates: int, repeats: int, compute_dtype: str = "float32",
                  conv_impl: str = "auto") -> dict:
    """:func:`profile_update` of ``routine``'s first phase on ``task`` (its chunk of
    ``updates`` updates), with the routine, dtype and camera size."""
    _, trainer, state, env_params, teacher_params = train_setup(
        task, routine, preset, num_envs, updates, 1, compute_dtype, conv_impl)
    return {"routine": routine, "compute_dtype": compute_dtype,
            "image_size": task.cfg.image_size,
            **profile_update(trainer, state, env_params, teacher_params, repeats)}


DTYPES = ["float32", "bfloat16"]

# Training rates the cost section turns into the FLOP/s they would need (env steps/s).
TARGET_RATES = {"1M": 1_000_000, "200k": 200_000, "50M in 10 min": 50_000_000 / 600}


def bench_cost(task: PointNav, routine: str, preset: TrainPreset, num_envs: int,
               compute_dtype: str = "float32", memory: bool = False,
               conv_impl: str = "lax") -> dict:
    """FLOPs and bytes per env step of ``routine``'s training, from XLA's cost analysis,
    without running anything: the pieces of one update (:func:`update_cost`) are lowered
    (convs in ``conv_impl``, by default ``lax.conv_general_dilated``, the form a GPU runs) on
    abstract arguments and their counts scaled by how often an update runs them (the policy
    forward and the teacher action ``rollout_len`` times, the minibatch gradient ``epochs x
    minibatches`` times).

    The counts cover the networks, the teacher's view and the losses, not the env step and the
    learner's own view, nor the optimiser; inside the gradient the GRU's ``lax.scan`` over time
    is counted for one step (XLA counts a loop body once), so the totals are lower bounds.
    ``tflops_at`` gives the FLOP/s each of :data:`TARGET_RATES` would take.

    With ``memory``, one whole update chunk is also compiled (not run) for XLA's estimate of
    its memory (``chunk_compiled_bytes``: arguments + outputs + temporaries), to see whether a
    configuration fits a device before any device time is spent on it. The estimate is the
    compiling backend's: fusion and conv workspaces differ between a CPU and a GPU. The memory
    is that of the preset's ``encode_chunks``; the FLOPs are always counted with one chunk,
    since XLA would count a chunked encoder's loop body once (rematerialisation's extra
    encoder forward is not counted).
    """
    cfg, trainer, state, env_params, teacher_params = train_setup(
        task, routine, dataclasses.replace(preset, encode_chunks=1), num_envs, 1, 1,
        compute_dtype, conv_impl)
    extra = {"encode_chunks": POINTNAV.net_config(cfg.view, preset).encode_chunks}
    if memory:
        t = time.perf_counter()
        setup = (trainer, state, env_params, teacher_params)
        if extra["encode_chunks"] != 1:
            setup = train_setup(task, routine, preset, num_envs, 1, 1, compute_dtype,
                                conv_impl)[1:]
        chunk = setup[0].chunk(0).lower(*setup[1:]).compile()
        extra.update(chunk_compiled_bytes=compiled_bytes(chunk),
                     chunk_compile_s=time.perf_counter() - t)
        del chunk
    cost = update_cost(trainer, state, env_params, teacher_params)
    fwd, grad = cost["forward"], cost["grad"]
    if "flops" not in fwd or "flops" not in grad:
        raise RuntimeError(f"{jax.default_backend()} gives no XLA cost analysis")
    teach = cost["teacher"] or {"flops": 0.0, "bytes_accessed": 0.0}  # RL: no teacher
    grads = cost["grads_per_update"]
    per_step = 1.0 / cfg.steps_per_update
    rollout_flops = (fwd["flops"] + teach["flops"]) * cfg.rollout_len * per_step
    sgd_flops = grad["flops"] * grads * per_step
    flops = rollout_flops + sgd_flops
    return {
        "routine": routine, "view": cfg.view, "compute_dtype": compute_dtype,
        "image_size": task.cfg.image_size, "num_envs": cfg.num_envs,
        "rollout_len": cfg.rollout_len, "grads_per_update": grads,
        "rollout_flops_per_step": rollout_flops, "sgd_flops_per_step": sgd_flops,
        "flops_per_step": flops,
        "bytes_per_step": (fwd["bytes_accessed"] + teach["bytes_accessed"]) * cfg.rollout_len
        * per_step + grad["bytes_accessed"] * grads * per_step,
        "tflops_at": {name: flops * rate / 1e12 for name, rate in TARGET_RATES.items()},
        **extra,
    }


def guarded(fn: Callable, *args) -> dict:
    """``fn(*args)``, or ``{"error": ...}`` when it fails (e.g. out of device memory), so that
    one case too big for the device does not lose the rest of the report."""
    try:
        return fn(*args)
    except Exception as err:  # noqa: BLE001  (any failure is recorded, then the next case runs)
        return {"error": f"{type(err).__name__}: {str(err).splitlines()[0][:300]}"}


def task_plans(tasks: list[str], presets: list[str], assignments: list[str]
               ) -> dict[str, tuple[str, dict]]:
    """``{task: (world preset, task options)}`` of the tasks section from ``--task-preset``
    (``PRESET`` for every task, ``TASK=PRESET`` for one) and ``--task-option``
    (``TASK.NAME=VALUE``); exits with one line naming a bad entry, before anything is built."""
    default, per_task = None, {}
    for entry in presets:
        task, sep, preset = entry.rpartition("=")
        if sep:
            per_task[task] = preset
        else:
            default = preset
    options: dict[str, dict] = {name: {} for name in tasks}
    for entry in assignments:
        field, sep, value = entry.partition("=")
        task, dot, option = field.partition(".")
        if not sep or not dot or task not in options:
            raise SystemExit(f"--task-option {entry!r}: expected TASK.NAME=VALUE with TASK one "
                             f"of --tasks ({', '.join(tasks)})")
        declared = {o.name: o for o in TASKS[task].options}
        if option not in declared:
            raise SystemExit(f"--task-option {entry!r}: {task} has options "
                             f"{sorted(declared) or 'none'}")
        options[task][option] = declared[option].type(value)
    unknown = set(per_task) - set(tasks)
    if unknown:
        raise SystemExit(f"--task-preset: {sorted(unknown)} are not among --tasks {tasks}")
    plans = {}
    for name in tasks:
        preset = per_task.get(name, default)
        spec = TASKS[name]
        if preset not in spec.world_presets:
            raise SystemExit(f"--task-preset: {name} has presets {sorted(spec.world_presets)}, "
                             f"not {preset!r}")
        for option in spec.options:
            message = option.check and option.check(options[name].get(option.name,
                                                                       option.default))
            if message:
                raise SystemExit(f"--task-option {name}.{option.name}: {message}")
        plans[name] = (preset, options[name])
    return plans


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sections", nargs="+", default=["env", "train", "mpe"],
                   choices=["env", "train", "mpe", "profile", "cost", "tasks", "task-profile"],
                   help="task-profile: the profile section for the --tasks (their table "
                   "routines among --routines, each with its --task-preset learner preset)")
    p.add_argument("--tasks", nargs="+", default=["furnmove"],
                   choices=sorted(set(TASKS) - {"pointnav"}),
                   help="tasks section: the registered tasks whose env is timed per view "
                   "(PointNav is the env section's)")
    p.add_argument("--task-preset", nargs="+", default=["cpu"], metavar="[TASK=]PRESET",
                   help="tasks section: the world preset of every task (PRESET) or of one "
                   "(TASK=PRESET), e.g. furnmove=paper predator_prey=paper")
    p.add_argument("--task-option", action="append", default=[], metavar="TASK.NAME=VALUE",
                   help="tasks section: a task option, e.g. predator_prey.n=6 (repeatable)")
    p.add_argument("--world", default=None, choices=sorted(POINTNAV.world_presets),
                   help="PointNav world preset (default: paper, or test with --quick)")
    p.add_argument("--train-preset", default=None, choices=sorted(POINTNAV.learner_presets),
                   help="learner sizes (default: paper, or cpu-small with --quick)")
    p.add_argument("--batch-sizes", type=int, nargs="+", default=None,
                   help="env batch sizes (default 1024 4096 16384 32768; 64 256 with --quick)")
    p.add_argument("--image-sizes", type=int, nargs="+", default=[64, 256])
    p.add_argument("--env-steps", type=int, default=None, help="steps per timed env call")
    p.add_argument("--train-envs", type=int, default=None,
                   help="envs of the training benchmark (default: the train preset's)")
    p.add_argument("--train-image", type=int, default=64, help="camera size when training")
    p.add_argument("--updates", type=int, default=None, help="updates per timed train call")
    p.add_argument("--routines", nargs="+", default=["expert", "directpix", "gridtopix"],
                   choices=list(POINTNAV.routines))
    p.add_argument("--dtypes", nargs="+", default=None, choices=["float32", "bfloat16"],
                   help="compute dtypes the profile and cost sections compare (default: both) "
                   "and the train section runs (default: float32)")
    p.add_argument("--devices", type=int, nargs="+", default=[1],
                   help="device counts of the training benchmark (fixed batch per device)")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--conv-impls", nargs="+", default=["auto"],
                   choices=sorted(CONV_IMPLS) + ["auto"],
                   help="conv implementations the train and profile sections compare "
                   "(same params)")
    p.add_argument("--encode-chunks", type=int, default=None, metavar="K",
                   help="pixel learners' losses encode frames in K rematerialised chunks "
                   "(default: the train preset's)")
    p.add_argument("--memory", action="store_true",
                   help="cost section: also compile one update chunk for XLA's memory estimate")
    p.add_argument("--quick", action="store_true", help="small sizes that finish on a CPU")
    p.add_argument("--out", default="results/bench")
    p.add_argument("--name", default=None, help="output file stem (default: the device)")
    args = p.parse_args(argv)
    q = args.quick
    args.world = args.world or ("test" if q else "paper")
    args.train_preset = args.train_preset or ("cpu-small" if q else "paper")
    args.batch_sizes = args.batch_sizes or ([64, 256] if q else [1024, 4096, 16384, 32768])
    args.env_steps = args.env_steps or (8 if q else 64)
    args.updates = args.updates or (1 if q else 4)
    args.repeats = args.repeats or (2 if q else 5)
    if min(args.batch_sizes + args.image_sizes + args.devices
           + [args.env_steps, args.updates, args.repeats, args.encode_chunks or 1]) <= 0:
        p.error("sizes, steps, updates, repeats, encode chunks and device counts must be "
                "positive")
    if max(args.devices) > jax.device_count():
        p.error(f"--devices {max(args.devices)}: only {jax.device_count()} devices are visible")
    # Checked before any section runs.
    args.task_plans = task_plans(args.tasks, args.task_preset, args.task_option)
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    given = sys.argv[1:] if argv is None else argv
    report: dict[str, Any] = {
        "device": device_name(), "backend": jax.default_backend(), "jax": jax.__version__,
        "python": platform.python_version(), "repeats": args.repeats,
        "command": " ".join(["python", "experiments/bench.py", *given]),
        "world": args.world, "train_preset": args.train_preset,
        "encode_chunks": args.encode_chunks, "env": [], "train": [],
        "mpe": [], "profile": [], "cost": [],
    }
    os.makedirs(args.out, exist_ok=True)
    stem = os.path.join(args.out, args.name or device_slug())

    def save():
        with open(stem + ".json", "w") as f:
            json.dump(report, f, indent=2)
        with open(stem + ".md", "w") as f:
            f.write(markdown(report))

    def train_preset() -> TrainPreset:
        preset = POINTNAV.learner_presets[args.train_preset]
        if args.encode_chunks is not None:
            preset = dataclasses.replace(preset, encode_chunks=args.encode_chunks)
        return preset

    built: list[PointNav] = []

    def world(image_size: int) -> PointNav:
        if not built:  # built once, on first use (the paper world takes a while)
            t = time.perf_counter()
            built.append(POINTNAV.make_env(POINTNAV.world_presets[args.world], {}))
            report["world_build_s"] = time.perf_counter() - t
            print(f"built the {args.world} world in {report['world_build_s']:.1f}s",
                  file=sys.stderr, flush=True)
        return built[0].with_views(image_size=image_size)

    def env_section():
        cases = [("grid", args.image_sizes[0])] + [("pixels", s) for s in args.image_sizes]
        for view, size in cases:
            for batch in args.batch_sizes:
                row = {"view": view, "batch": batch, "steps": args.env_steps}
                if view == "pixels":
                    row["image_size"] = size
                row.update(guarded(bench_env, world(size), view, batch, args.env_steps,
                                   args.repeats))
                report["env"].append(row)
                print(f"env {view:6s} {size:4d}px batch {batch:6d}: {brief(row)}",
                      file=sys.stderr, flush=True)
                save()

    def train_section():
        preset = train_preset()
        per_device = args.train_envs or preset.num_envs
        task = world(args.train_image)
        # float32 unless --dtypes is given: the profile is where dtypes are compared.
        dtypes = args.dtypes or ["float32"]
        for routine, dtype, impl, k in itertools.product(args.routines, dtypes,
                                                         args.conv_impls, args.devices):
            # Weak scaling: a fixed batch per device.
            res = guarded(bench_train, task, routine, preset, per_device * k, args.updates,
                          args.repeats, k, dtype, impl)
            res.update(routine=routine, devices=k, image_size=task.cfg.image_size,
                       compute_dtype=dtype, conv_impl=impl, peak_bytes=peak_bytes())
            one = next((r for r in report["train"] if r["routine"] == routine
                        and r["devices"] == 1 and r.get("compute_dtype", "float32") == dtype
                        and r.get("conv_impl", "auto") == impl and "error" not in r), None)
            if one is not None and "error" not in res:
                res["scaling_efficiency"] = res["frames_per_s"] / (k * one["frames_per_s"])
            report["train"].append(res)
            print(f"train {routine} {dtype} {impl} convs on {k} device(s): {brief(res)}",
                  file=sys.stderr, flush=True)
            save()

    def mpe_section():
        for predators in (3, 6):
            for batch in args.batch_sizes:
                row = {"predators": predators, "batch": batch, "steps": args.env_steps,
                       **guarded(bench_mpe, batch, args.env_steps, args.repeats, predators)}
                report["mpe"].append(row)
                shown = row.get("error") or (f"ours {row['ours_steps_per_s']:,.0f} vs JaxMARL "
                                             f"{row['jaxmarl_steps_per_s']:,.0f} steps/s")
                print(f"mpe n={predators} batch {batch}: {shown}", file=sys.stderr, flush=True)
                save()

    def add_profile(row: dict, label: str):
        report["profile"].append(row)
        shown = row.get("error") or (
            f"{row['frames_per_s']:,.0f} frames/s, update {row['update_s']:.3f}s; alone: "
            f"collect {row['collect_s']:.3f}s, learn {row['learn_s']:.3f}s")
        print(f"profile {label}: {shown}", file=sys.stderr, flush=True)
        save()

    def profile_section():
        preset = train_preset()
        task = world(args.train_image)
        for routine, dtype, impl in itertools.product(args.routines, args.dtypes or DTYPES,
                                                      args.conv_impls):
            row = {"routine": routine, "compute_dtype": dtype, "conv_impl": impl,
                   **guarded(bench_profile, task, routine, preset,
                             args.train_envs or preset.num_envs, args.updates, args.repeats,
                             dtype, impl)}
            add_profile(row, f"{routine} {dtype} {impl} convs")

    def cost_section():
        preset = train_preset()
        for routine in args.routines:
            # The expert's grid view has no camera: one image size is enough.
            sizes = args.image_sizes[:1] if routine == "expert" else args.image_sizes
            for size in sizes:
                for dtype in args.dtypes or DTYPES:
                    row = {"routine": routine, "compute_dtype": dtype,
                           **guarded(bench_cost, world(size), routine, preset,
                                     args.train_envs or preset.num_envs, dtype,
                                     args.memory)}
                    report["cost"].append(row)
                    shown = row.get("error") or (
                        f"{row['flops_per_step'] / 1e9:.3f} GFLOP per env step")
                    print(f"cost {routine} {size}px {dtype}: {shown}", file=sys.stderr,
                          flush=True)
                    save()

    def tasks_section():
        for name, (preset, options) in args.task_plans.items():
            spec = TASKS[name]
            env = spec.build_env(spec.settings(preset, spec.default_reward, options))
            structure = spec.reward_structures[spec.default_reward]
            # None: the step alone (dynamics, rules and rewards, no view rendered).
            for view, batch in itertools.product((None, *env.view_names), args.batch_sizes):
                row = {"task": name, "view": view or "none", "batch": batch,
                       "steps": args.env_steps, "preset": preset, **options}
                if view == "pixels":
                    cfg = env.cfg
                    row["image_size"] = getattr(cfg, "image_size", None) or (
                        f"{cfg.image_width}x{cfg.image_height}" if hasattr(cfg, "image_width")
                        else None)
                row.update(guarded(bench_env, env, view, batch, args.env_steps, args.repeats,
                                   structure))
                report["env"].append(row)
                print(f"env {name} {row['view']:6s} batch {batch:6d}: {brief(row)}",
                      file=sys.stderr, flush=True)
                save()

    def task_profile_section():
        for name, (preset, options) in args.task_plans.items():
            spec = TASKS[name]
            settings = spec.settings(preset, spec.default_reward, options)
            for routine in [r for r in spec.table_routines if r in args.routines]:
                row = {"routine": f"{name} {routine}", "task": name, "task_routine": routine,
                       "preset": preset, **options,
                       **guarded(bench_task_profile, spec, settings, routine, args.updates,
                                 args.repeats, args.train_envs)}
                row.setdefault("compute_dtype", "float32")
                add_profile(row, f"{name} {preset} {routine}")

    sections = {"env": env_section, "train": train_section, "mpe": mpe_section,
                "profile": profile_section, "cost": cost_section, "tasks": tasks_section,
                "task-profile": task_profile_section}
    for section in args.sections:  # in the order given
        sections[section]()
    save()
    print(markdown(report))
    return report


if __name__ == "__main__":
    main()
