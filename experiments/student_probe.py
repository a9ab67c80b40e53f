"""How well can a student see what its grid expert acts on? An offline probe, for any task with
a vector grid view.

The grid expert (a run folder, e.g. ``runs/predator_prey/cpu-1m/n6/shaped/expert/seed0``) plays
its own sampled actions on ``--envs`` training episodes; every visited state and the expert's
action probabilities there are stored. Students are then fitted to those probabilities by the
GridToPix loss (:func:`g2p_jax.distill.cross_entropy`) for ``--updates`` minibatches, each
student seeing its own view of the same states:

- ``grid``: the expert's MLP on the full grid vector (what a perfect perception would reach);
- ``grid-<mask>``: the same MLP with some entries of the vector zeroed (:data:`MASKS`: what one
  frame of pixels cannot show, such as velocities or the sticky-action state);
- ``pixels-<S>-<widths>[-<core>]``: the task's CNN on an S x S image of the same state
  (``<W>x<H>`` where the task's frames are rectangular), with those conv widths, and no
  recurrent core (or ``gru``/``lstm``: the training student's core, run from a zero carry).

A single state is all a student sees, so a core adds only its gates: with one, the probe tells
whether the recurrent architecture alone, on the same states and loss, slows the fit. For each
it reports the held-out cross-entropy, its KL to the expert (cross-entropy less the expert's
entropy), the agreement of the argmax actions, and the task's metrics of the fitted student on
its fixed evaluation episodes (behaviour cloning: no DAgger, so this is a lower bound of what
the distribution shift allows). The expert's own scores are the first row. Output:
``<out>/probe.json`` and ``<out>/probe.md``.

    python experiments/student_probe.py predator_prey \\
        runs/predator_prey/cpu-1m/n6/shaped/expert/seed0 --option n=6 --reward shaped \\
        --out results/predator_prey/diagnosis/student-probe-n6-shaped
    python experiments/student_probe.py football runs/football/cpu/terminal/expert/seed0 \\
        --preset cpu --students grid grid-noveloc grid-nosticky grid-frame pixels-48x36-8,16,16 \\
        --out results/football/diagnosis/student-probe-terminal
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from g2p_envs.core import wrap_for_training
from g2p_jax.checkpoint import load_policy
from g2p_jax.distill import cross_entropy
from g2p_jax.evaluate import make_evaluate, summarize
from g2p_jax.experiment import device_name
from g2p_jax.networks import (
    CORES,
    NetConfig,
    check_image_size,
    init_params,
    initial_carry,
    make_policy,
)
from g2p_jax.optim import make_optimizer
from g2p_jax.rollout import env_view, fold_agents
from g2p_tasks import TASKS


def _zero(*spans: tuple[int, int]) -> Callable[[int], np.ndarray]:
    """A mask over a vector of ``size`` entries that zeroes the half-open index ``spans``
    (negative indices count from the end)."""
    def mask(size: int) -> np.ndarray:
        m = np.ones(size, np.float32)
        for a, b in spans:
            m[slice(a, b if b != 0 else None)] = 0.0
        return m
    return mask


def _pp_noveloc(env) -> Callable[[int], np.ndarray]:
    # Predator-prey's vector: own velocity first (2), the prey's velocities last (2 per prey).
    return _zero((0, 2), (-2 * env.num_prey, 0))


def _football(*groups: str) -> Callable:
    # Football's vector per player (Football.vector_obs): own position 0-1, velocity 2-3,
    # facing 4-5; five other bodies of (relative position, velocity) 6-25; the goal 26-27; the
    # owner 28-33; sticky direction 34-42, sprint and dribble 43-44; flight, cooldown, t 45-47.
    spans = {"vel": [(2, 4)] + [(8 + 4 * k, 10 + 4 * k) for k in range(5)],
             "sticky": [(4, 6), (34, 45)], "flags": [(45, 48)]}
    return lambda env: _zero(*(s for g in groups for s in spans[g]))


# Per task: mask name -> (env -> (vector size -> f32 mask)).
MASKS: dict[str, dict[str, Callable]] = {
    "predator_prey": {"noveloc": _pp_noveloc},
    "football": {"noveloc": _football("vel"), "nosticky": _football("sticky"),
                 # What one frame shows: positions and the owner alone.
                 "frame": _football("vel", "sticky", "flags")},
}
# Per task: the world's image-size fields, in the order ``pixels-<W>x<H>`` names them.
SIZE_FIELDS: dict[str, tuple[str, ...]] = {
    "predator_prey": ("image_size",),
    "football": ("image_width", "image_height"),
}


def probe_env(env, masks: dict[str, Callable]):
    """``env`` rebuilt with one more view per mask, ``grid-<mask>``: the grid vector with the
    mask's entries set to 0."""
    base = type(env)
    built = {name: make(env) for name, make in masks.items()}

    class ProbeEnv(base):
        view_names = tuple(base.view_names) + tuple(f"grid-{m}" for m in masks)

        def view(self, name: str, state, params) -> dict:
            if not (name.startswith("grid-") and name[5:] in built):
                return super().view(name, state, params)
            vec = super().view("grid", state, params)["vec"]
            return {"vec": vec * jnp.asarray(built[name[5:]](vec.shape[-1]))}

    return ProbeEnv(env.cfg)


def collect(env, expert, expert_params, num_envs: int, steps: int, key: jax.Array):
    """``steps`` steps of ``num_envs`` auto-resetting episodes under the expert's sampled
    actions. Returns (states: the env's inner states, leaves [steps * num_envs, ...]; probs:
    f32[steps * num_envs, n, A] the expert's action probabilities in them)."""
    env_params = env.default_params
    n = env.num_agents
    carry0 = initial_carry(expert, num_envs, n)

    def step(carry, key):
        state = carry
        k_act, k_step = jax.random.split(key)
        obs = jax.tree.map(fold_agents, env_view(env, "grid", state, env_params))
        _, pi, _ = expert.apply(expert_params, obs, carry0, jnp.ones((num_envs * n,), bool))
        action = pi.sample(seed=k_act).reshape(num_envs, n)
        probs = pi.probs.reshape(num_envs, n, -1)
        keys = jax.random.split(k_step, num_envs)
        nxt, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, action, env_params)
        return nxt, (env.unwrap_state(state), probs)

    k_reset, k_run = jax.random.split(key)
    state, _ = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs),
                                                       env_params)
    _, (states, probs) = jax.lax.scan(step, state, jax.random.split(k_run, steps))
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), states)
    return flat, probs.reshape((-1,) + probs.shape[2:])


@dataclasses.dataclass
class Student:
    name: str
    view: str
    pixels: dict[str, int]  # the world's pixel fields this student's frames use
    net: NetConfig


def fit(student: Student, make: Callable, structure, split: str, metric_keys: list[str],
        train, test, updates: int, batch_states: int, lr: float, key: jax.Array,
        eval_key: jax.Array, progress: bool = True) -> dict:
    """Fits ``student`` to the expert's probabilities on ``train`` = (states, probs); scores it
    on ``test`` and on the fixed ``split`` episodes. ``make(pixel fields) -> probe env``."""
    env = make(student.pixels)
    env_params = env.default_params
    n = env.num_agents
    network = make_policy(student.net)
    k_init, k_train = jax.random.split(key)
    params = init_params(network, k_init, env.observation_spec(student.view, env_params))
    opt = make_optimizer(lr, 1e-5, 0.5)
    opt_state = opt.init(params)
    carry = initial_carry(network, batch_states, n)
    start = jnp.ones((batch_states * n,), bool)

    def loss_fn(params, states, probs):
        obs = jax.tree.map(fold_agents, env_view(env, student.view, states, env_params))
        _, pi, _ = network.apply(params, obs, carry, start)
        target = fold_agents(probs)
        ce = cross_entropy(target, pi.logits).mean()
        agree = (pi.mode() == target.argmax(-1)).astype(jnp.float32).mean()
        return ce, agree

    @jax.jit
    def update(params, opt_state, key):
        idx = jax.random.randint(key, (batch_states,), 0, train[1].shape[0])
        states, probs = jax.tree.map(lambda x: x[idx], train)
        (ce, agree), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, states, probs)
        upd, opt_state = opt.update(grads, opt_state, params)
        return optax.apply_updates(params, upd), opt_state, ce, agree

    @jax.jit
    def score(params, states, probs):
        return loss_fn(params, states, probs)

    def held_out(params):
        total, agree, count = 0.0, 0.0, 0
        for i in range(0, test[1].shape[0] - batch_states + 1, batch_states):
            s, p = jax.tree.map(lambda x, i=i: x[i:i + batch_states], test)
            ce, ag = score(params, s, p)
            total, agree, count = total + float(ce), agree + float(ag), count + 1
        return total / count, agree / count

    t0 = time.perf_counter()
    curve = []
    keys = jax.random.split(k_train, updates)
    for u in range(updates):
        params, opt_state, ce, agree = update(params, opt_state, keys[u])
        if (u + 1) % max(1, updates // 10) == 0 or u + 1 == updates:
            test_ce, test_agree = held_out(params)
            curve.append({"update": u + 1, "train_ce": float(ce), "test_ce": test_ce,
                          "test_agreement": test_agree})
            if progress:
                print(f"  {student.name} {u + 1}/{updates}: train ce {float(ce):.3f}, test ce "
                      f"{test_ce:.3f}, agreement {test_agree:.3f} "
                      f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    fit_seconds = time.perf_counter() - t0
    evaluate = jax.jit(make_evaluate(wrap_for_training(env, structure), student.view, network,
                                     split=split))
    scores = summarize(evaluate(params, env_params, eval_key))
    return {"name": student.name, "view": student.view, "pixels": student.pixels,
            "net": student.net.to_dict(), "curve": curve, "fit_seconds": fit_seconds,
            "eval": {k: scores[k] for k in metric_keys}}


def _key_value(text: str, flag: str, parser: argparse.ArgumentParser) -> tuple[str, str]:
    if "=" not in text:
        parser.error(f"{flag} {text!r}: expected NAME=VALUE")
    name, value = text.split("=", 1)
    return name, value


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="student_probe.py", description=__doc__.splitlines()[0])
    p.add_argument("task", choices=sorted(MASKS), help="a task with a vector grid view")
    p.add_argument("expert", help="the grid expert's run folder (or an exported policy)")
    p.add_argument("--out", required=True)
    p.add_argument("--preset", default=None, help="the task preset of the world and learners "
                   "(default: the task's)")
    p.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                   help="a task option, e.g. n=6 (repeatable)")
    p.add_argument("--reward", default=None, help="the reward structure the students are "
                   "scored under (default: the task's)")
    p.add_argument("--envs", type=int, default=256, help="episodes collected at once")
    p.add_argument("--steps", type=int, default=100, help="steps collected per episode slot")
    p.add_argument("--updates", type=int, default=3000)
    p.add_argument("--batch-states", type=int, default=128, help="states per minibatch "
                   "(x the agents' rows)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--students", nargs="+", default=None,
                   help="grid, grid-<mask>, or pixels-<size>-<conv widths>[-<core>] (size S or "
                   "WxH; core none (default), gru or lstm); "
                   "default: grid, every mask, and the preset's frames at two conv widths")
    p.add_argument("--feature-norm", default="preset", choices=("preset", "on", "off"),
                   help="the pixel students' LayerNorm over their CNN features (NetConfig."
                   "feature_norm): as the preset's pixel model has it, or on, or off")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    spec = TASKS[args.task]
    args.preset = args.preset or spec.default_preset
    args.reward = args.reward or spec.default_reward
    if args.preset not in spec.world_presets:
        p.error(f"--preset {args.preset}: not a preset of {args.task} "
                f"({', '.join(sorted(spec.world_presets))})")
    if args.reward not in spec.reward_structures:
        p.error(f"--reward {args.reward}: not a reward structure of {args.task} "
                f"({', '.join(sorted(spec.reward_structures))})")
    known = {o.name: o for o in spec.options}
    options = {o.name: o.default for o in spec.options}
    for text in args.option:
        name, value = _key_value(text, "--option", p)
        if name not in known:
            p.error(f"--option {name}: not an option of {args.task} "
                    f"({', '.join(sorted(known)) or 'none'})")
        options[name] = known[name].type(value)
    args.options = options
    if args.students is None:
        size = "x".join(str(getattr(spec.world_presets[args.preset], f))
                        for f in SIZE_FIELDS[args.task])
        args.students = (["grid"] + [f"grid-{m}" for m in MASKS[args.task]]
                         + [f"pixels-{size}-8,16,16", f"pixels-{size}-32,64,64"])
    args.parsed = []
    for name in args.students:
        if name == "grid" or (name.startswith("grid-") and name[5:] in MASKS[args.task]):
            args.parsed.append((name, None, None, None))
        elif name.startswith("pixels-") and name.count("-") in (2, 3):
            _, size, widths, *core = name.split("-")
            dims = size.split("x")
            fields = SIZE_FIELDS[args.task]
            if len(dims) not in (1, len(fields)) or not all(
                    d.isdigit() for d in dims) or not all(
                    w.isdigit() for w in widths.split(",")) or not set(core) <= set(CORES):
                p.error(f"student {name!r}: expected pixels-<size>-<widths>[-<core>], size "
                        f"{'x'.join(['N'] * len(fields))} or N, core one of "
                        f"{', '.join(CORES)}")
            dims = dims * len(fields) if len(dims) == 1 else dims
            args.parsed.append((name, dict(zip(fields, map(int, dims),
                                               strict=True)),
                                tuple(int(w) for w in widths.split(",")),
                                core[0] if core else "none"))
        else:
            p.error(f"unknown student {name!r}: grid, "
                    + ", ".join(f"grid-{m}" for m in MASKS[args.task])
                    + " or pixels-<size>-<widths>[-<core>]")
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    spec = TASKS[args.task]
    preset = spec.learner(args.preset, args.reward)
    world = spec.world_presets[args.preset]
    structure = spec.reward_structures[args.reward]
    masks = MASKS[args.task]

    @functools.cache
    def build(pixels: tuple[tuple[str, int], ...]):
        cfg = dataclasses.replace(world, **dict(pixels)) if pixels else world
        return probe_env(spec.make_env(cfg, args.options), masks)

    def make(pixels: dict[str, int] | None):
        # One env per frame size: the size check before collecting and the student's fit
        # share it (building one costs seconds for the MJX tasks).
        return build(tuple(sorted((pixels or {}).items())))

    students = []
    for name, pixels, widths, core in args.parsed:
        if pixels is None:
            students.append(Student(name, name, {}, spec.net_config("grid", preset)))
        else:
            net = spec.net_config("pixels", preset)
            norm = {"preset": net.feature_norm, "on": True, "off": False}[args.feature_norm]
            net = dataclasses.replace(net, conv_widths=widths, core=core, feature_norm=norm)
            students.append(Student(name, "pixels", pixels, net))
    for student in students:  # a frame too small for its CNN fails here, before any compute
        if student.view == "pixels":
            probe = make(student.pixels)
            shape = probe.observation_spec("pixels", probe.default_params)[
                student.net.image_key].shape
            try:
                check_image_size(student.net, shape[1:])
            except ValueError as err:
                raise SystemExit(f"error: student {student.name}: {err}") from None
    loaded = load_policy(args.expert)
    if loaded.view != "grid":
        raise SystemExit(f"error: {args.expert} holds a {loaded.view} policy, not a grid expert")

    env = wrap_for_training(make(None), structure)
    expert = make_policy(loaded.net)
    key = jax.random.PRNGKey(args.seed)
    k_train, k_test, k_eval, k_fit = jax.random.split(key, 4)
    t0 = time.perf_counter()
    train = jax.jit(collect, static_argnums=(0, 1, 3, 4))(env, expert, loaded.params,
                                                           args.envs, args.steps, k_train)
    test = jax.jit(collect, static_argnums=(0, 1, 3, 4))(env, expert, loaded.params,
                                                          max(args.envs // 4, 1), args.steps,
                                                          k_test)
    probs = test[1]
    entropy = float(-(probs * jnp.log(jnp.maximum(probs, 1e-12))).sum(-1).mean())
    print(f"collected {train[1].shape[0]} + {test[1].shape[0]} states "
          f"({time.perf_counter() - t0:.0f} s); expert entropy {entropy:.3f}", file=sys.stderr)
    metrics = list(spec.metrics)
    keys = [m.key for m in metrics]
    evaluate = jax.jit(make_evaluate(env, "grid", expert, split=spec.eval_split))
    expert_scores = summarize(evaluate(loaded.params, env.default_params, k_eval))
    expert_scores = {k: expert_scores[k] for k in keys}
    rows = []
    for i, student in enumerate(students):
        rows.append(fit(student, make, structure, spec.eval_split, keys, train, test,
                        args.updates, args.batch_states, args.lr,
                        jax.random.fold_in(k_fit, i), k_eval))
    given = argv if argv is not None else sys.argv[1:]
    out = {"task": args.task, "expert": args.expert, "options": args.options,
           "preset": args.preset, "reward": args.reward, "device": device_name(),
           "command": " ".join(["python", "experiments/student_probe.py", *given]),
           "train_states": int(train[1].shape[0]), "test_states": int(test[1].shape[0]),
           "expert_entropy": entropy, "expert_eval": expert_scores, "students": rows}
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "probe.json"), "w") as f:
        json.dump(out, f, indent=1)
    opts = "".join(f", {k} = {v}" for k, v in args.options.items())
    labels = [f"{m.label or m.name} ({spec.eval_split})" for m in metrics]
    norms = {s.net.feature_norm for s in students if s.view == "pixels"}
    normed = ("normalised (LayerNorm)" if norms == {True} else "not normalised"
              if norms == {False} else "-")
    lines = [f"Student probe: {args.task}{opts}, preset {args.preset}, {args.reward} reward, "
             f"{out['device']}; {out['train_states']} training states, {out['test_states']} "
             f"held out, {args.updates} updates of {args.batch_states} states; the pixel "
             f"students' features {normed}.", "",
             f"`{out['command']}`", "",
             "| student | held-out CE | KL to expert | agreement | " + " | ".join(labels)
             + " | fit time |", "|---" * (5 + len(labels)) + "|",
             f"| expert (entropy {entropy:.3f}) | - | - | - | "
             + " | ".join(f"{m.scale * expert_scores[m.key]:{m.fmt}}" for m in metrics) + " | - |"]
    for r in rows:
        last = r["curve"][-1]
        lines.append(f"| {r['name']} | {last['test_ce']:.3f} | {last['test_ce'] - entropy:.3f} | "
                     f"{last['test_agreement']:.3f} | "
                     + " | ".join(f"{m.scale * r['eval'][m.key]:{m.fmt}}" for m in metrics)
                     + f" | {r['fit_seconds']:.0f} s |")
    with open(os.path.join(args.out, "probe.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return out


if __name__ == "__main__":
    main()
