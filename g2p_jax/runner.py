"""The host loop: jitted chunks of updates with a progress bar, JSONL metrics, evaluation on the
fixed episodes at chosen fractions of the budget, and Orbax checkpoints after every chunk, from
which an interrupted run resumes exactly."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
from jax.sharding import Mesh
from tqdm import tqdm

from g2p_envs.core import Env
from g2p_jax import checkpoint
from g2p_jax.errors import CheckpointError, ConfigMismatchError, NonFiniteError
from g2p_jax.evaluate import make_evaluate, summarize
from g2p_jax.parallel import DATA, check_seeds_divisible, replicated, shard_seeds
from g2p_jax.rollout import Teacher
from g2p_jax.routines import NONFINITE, TrainConfig, Trainer


def frac_label(frac: float) -> str:
    return f"@{round(frac * 100):d}%"


def strict_json(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None, so that it dumps as strict JSON
    (``NaN`` and ``Infinity`` are not JSON)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict_json`'s ``obj`` (never a bare NaN)."""
    return json.dumps(strict_json(obj), allow_nan=False, **kwargs)


def read_jsonl(path: str) -> list[dict]:
    """The records of a JSONL file (none when it does not exist)."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def read_evals(path: str) -> dict[str, dict[str, float]]:
    """``{"@10%": {metric: mean}, ...}``: the evaluations a run's metrics file records."""
    return {frac_label(r["frac"]): {k: r[k] for k in r["metrics"]}
            for r in read_jsonl(path) if r["kind"] == "eval"}


def _write_jsonl(path: str, records: list[dict]) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        for r in records:
            f.write(dumps(r) + "\n")
    os.replace(tmp, path)


def _append_jsonl(path: str, records: list[dict]) -> None:
    with open(path, "a") as f:
        for r in records:
            f.write(dumps(r) + "\n")
        f.flush()
        os.fsync(f.fileno())


def pop_nonfinite(metrics: dict[str, Any]) -> dict[str, int]:
    """Removes the finite-check's entries (:data:`g2p_jax.routines.NONFINITE`) from a chunk's
    ``metrics``; returns ``{quantity: index of its first non-finite update}`` of those that
    were not finite."""
    bad = {}
    for k in [k for k in metrics if k.startswith(NONFINITE)]:
        first = int(metrics.pop(k))
        if first >= 0:
            bad[k[len(NONFINITE):]] = first
    return bad


def nonfinite_message(name: str, bad: dict[str, int], chunk: int, num_chunks: int,
                      first_update: int) -> str:
    """One line naming the first non-finite quantity of chunk ``chunk`` (0-based), its
    update (1-based over the run) and the checkpoint that is kept."""
    # Of the quantities first non-finite at the same update, name the loss terms first.
    first = ("policy_loss", "value_loss", "il_loss", "cordial_loss", "entropy")
    rank = {q: first.index(q) if q in first else len(first) + (q == "grad_norm")
            + 2 * (q == "params") for q in bad}
    quantity = min(bad, key=lambda q: (bad[q], rank[q], q))
    kept = f"checkpoint {chunk} is kept" if chunk else "no checkpoint was written"
    return (f"{name}: {quantity} is not finite at update {first_update + bad[quantity] + 1} "
            f"(chunk {chunk + 1} of {num_chunks}); stopped, {kept} (lower the learning rate, "
            "or look for inputs that overflow)")


def chunk_record(metrics: dict[str, Any]) -> dict[str, float]:
    """Turns a chunk's reduced metrics into means: ``<m>_sum / episodes`` -> ``train_<m>``."""
    m = {k: float(v) for k, v in metrics.items()}
    episodes = m.pop("episodes")
    out = {"train_episodes": episodes}
    for k in list(m):
        if k.endswith("_sum"):
            value = m.pop(k)
            out["train_" + k[: -len("_sum")]] = value / episodes if episodes > 0 else float("nan")
    out.update(m)
    return out


def make_run_evaluate(trainer: Trainer):
    """The evaluation :func:`run` scores its checkpoints with: ``evaluate(params, env_params,
    key) -> dict of f32[num_episodes] metrics`` on the fixed episodes of the config's split
    (:func:`g2p_jax.evaluate.make_evaluate`), not jitted."""
    config = trainer.config
    return make_evaluate(trainer.env, config.view, trainer.network, config.eval_split)


def normalized_config(config: TrainConfig) -> dict:
    """``config`` as the JSON values a checkpoint stores, for comparing with a stored one."""
    return json.loads(json.dumps(config.to_dict()))


def config_differences(stored: Any, wanted: Any, prefix: str = "") -> list[str]:
    """``"field: stored -> wanted"`` for every leaf where two JSON-like configs differ
    (nested fields dotted, e.g. ``ppo.lr: 0.0003 -> 0.001``)."""
    if isinstance(stored, dict) and isinstance(wanted, dict):
        out = []
        for k in sorted(set(stored) | set(wanted)):
            out += config_differences(stored.get(k), wanted.get(k), f"{prefix}{k}.")
        return out
    return [] if stored == wanted else [f"{prefix.rstrip('.')}: {stored} -> {wanted}"]


def _stack(trees: Sequence[Any]) -> Any:
    """Trees of one structure stacked along a new leading (seed) axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _slice(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


def run(
    config: TrainConfig,
    env: Env,
    env_params: Any,
    out_dir: str,
    teacher: Teacher | None = None,
    run_info: dict | None = None,
    resume: bool = True,
    progress: bool = True,
    max_chunks: int | None = None,
    mesh: Mesh | None = None,
    time_limit_s: float | None = None,
    progress_metrics: Sequence[str] = (),
    name: str | None = None,
) -> dict[str, dict[str, float]]:
    """Train ``config`` on ``env`` (wrapped for training), writing under ``out_dir``:
    ``metrics.jsonl`` (one ``"kind": "train"`` record per chunk, one ``"kind": "eval"`` record
    per evaluation), ``checkpoints/`` and ``config.json``.

    Resumes from the latest checkpoint when ``resume`` and one exists with the same config.
    ``max_chunks`` stops after that many chunks in this call (for jobs with a deadline; the next
    call resumes). ``time_limit_s`` likewise stops, after a chunk, when another chunk as long as
    the last would end past that many seconds from this call's start. ``mesh`` splits the
    environment batch over its devices (:mod:`g2p_jax.parallel`); checkpoints are device-count
    independent, so a run resumes on another number of devices. The progress bar, titled
    ``name`` (default: the routine), shows the imitation loss and, for each evaluation metric
    key in ``progress_metrics``, its training-episode mean and its last evaluation. Returns
    ``{"@10%": {metric: mean}, ...}`` for every evaluation fraction reached.
    """
    return run_seeds([config], env, env_params, [out_dir], [teacher], [run_info], resume=resume,
                     progress=progress, max_chunks=max_chunks, mesh=mesh,
                     time_limit_s=time_limit_s, progress_metrics=progress_metrics,
                     name=name)[0]


def run_seeds(
    configs: Sequence[TrainConfig],
    env: Env,
    env_params: Any,
    out_dirs: Sequence[str],
    teachers: Sequence[Teacher | None] | None = None,
    run_infos: Sequence[dict | None] | None = None,
    resume: bool = True,
    progress: bool = True,
    max_chunks: int | None = None,
    mesh: Mesh | None = None,
    time_limit_s: float | None = None,
    progress_metrics: Sequence[str] = (),
    name: str | None = None,
) -> list[dict[str, dict[str, float]]]:
    """:func:`run` for S runs that differ only in their seed, trained together: every chunk is
    one ``jit(vmap(chunk))`` over the seeds' stacked train states, so one device trains them at
    once. Run ``i`` writes under ``out_dirs[i]`` exactly what :func:`run` writes (its own
    metrics, config and checkpoints), learns from ``teachers[i]`` (e.g. its own seed's expert;
    all of one kind and network) and is evaluated on the same fixed episodes as the others,
    one seed after another. One run (S = 1) is :func:`run`'s plain unvmapped path.

    Resuming starts every run at the oldest chunk among their newest checkpoints (a crash
    between two runs' saves costs the runs ahead one chunk); runs further apart than the kept
    checkpoints are refused (:class:`CheckpointError`): resume them apart. A non-finite value
    in any run stops all of them, keeping each one's last good checkpoint. ``mesh``: with one
    run, it splits the environment batch (as :func:`run`); with several, it splits the seeds,
    each device training ``S / num_devices`` whole runs (S must divide; the numbers are each
    seed's on one device, to float rounding). Returns each run's evaluations, as :func:`run`
    does."""
    t_call = time.perf_counter()
    num = len(configs)
    teachers = list(teachers) if teachers is not None else [None] * num
    run_infos = list(run_infos) if run_infos is not None else [None] * num
    if num == 0 or not len(out_dirs) == len(teachers) == len(run_infos) == num:
        raise ValueError(f"run_seeds: {num} configs, {len(out_dirs)} out dirs, "
                         f"{len(teachers)} teachers and {len(run_infos)} run infos; give one "
                         "of each per run")
    base = configs[0]
    seeds = [c.seed for c in configs]
    if len(set(seeds)) != num:
        raise ValueError(f"run_seeds: seeds {seeds} repeat")
    for c in configs[1:]:
        differ = config_differences(normalized_config(base), normalized_config(
            dataclasses.replace(c, seed=base.seed)))
        if differ:
            raise ValueError(f"run_seeds: seed {c.seed}'s config differs from seed {base.seed}'s "
                             f"in more than the seed ({'; '.join(differ[:3])})")
    if len({t is None for t in teachers}) > 1:
        raise ValueError("run_seeds: either every run has a teacher or none has")
    stacked = num > 1
    seed_mesh = mesh if stacked else None
    if seed_mesh is not None:
        check_seeds_divisible(num, seed_mesh)
        mesh = None  # the trainer's own mesh splits environments; here the seeds are split
    label = name or base.routine
    tags = [label if not stacked else f"{label} seed {s}" for s in seeds]
    ckpt_dirs = [os.path.join(d, "checkpoints") for d in out_dirs]
    log_paths = [os.path.join(d, "metrics.jsonl") for d in out_dirs]
    for d in out_dirs:
        os.makedirs(d, exist_ok=True)
    trainer = Trainer(base, env, teachers[0], mesh=mesh)
    if teachers[0] is None:
        teacher_params = None
    elif stacked:
        teacher_params = _stack([t.params for t in teachers])
    else:
        teacher_params = trainer.replicate(teachers[0].params)
    env_params = trainer.replicate(env_params)
    saved_configs = [{"train": c.to_dict(), "net": c.net.to_dict(), "view": c.view,
                      "routine": c.routine, **(info or {})}
                     for c, info in zip(configs, run_infos, strict=True)]

    if stacked:
        keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
        fresh = jax.jit(jax.vmap(trainer.init, in_axes=(0, None)))(keys, env_params)
        fresh_states = [_slice(fresh, i) for i in range(num)]
    else:
        fresh_states = [trainer.init(jax.random.PRNGKey(base.seed), env_params)]
    template = fresh_states[0]
    found: list[Any] = [None] * num
    if resume:
        for i in range(num):
            def read(step: int, i: int = i) -> Any:
                # The config is compared before the state is restored: a run of another size
                # (e.g. other --num-envs) has arrays of other shapes, which would fail less
                # clearly. Through from_dict first, so a config saved before a field existed
                # reads with that field's default (a run resumes across library versions that
                # only add options).
                stored = normalized_config(TrainConfig.from_dict(
                    checkpoint.read_config(ckpt_dirs[i], step)["train"]))
                differ = config_differences(stored, normalized_config(configs[i]))
                if differ:
                    raise ConfigMismatchError(
                        f"{out_dirs[i]} holds a run with another config ({'; '.join(differ[:3])}"
                        f"{'; ...' if len(differ) > 3 else ''}); delete it (the experiment "
                        "scripts' --fresh) or write elsewhere")
                return checkpoint.restore(ckpt_dirs[i], template, step)[0]

            found[i] = checkpoint.newest_readable(ckpt_dirs[i], read)
    steps = [0 if f is None else f[0] for f in found]
    first_chunk = min(steps)
    if first_chunk == 0 and any(steps):
        raise CheckpointError(
            f"{tags[steps.index(0)]} has no checkpoint while seed {seeds[steps.index(max(steps))]} "
            f"is at chunk {max(steps)}: resume the seeds apart")
    states = []
    for i in range(num):
        if found[i] is None:
            if os.path.isdir(ckpt_dirs[i]) and not resume:
                raise FileExistsError(f"{ckpt_dirs[i]} exists; remove it or resume")
            states.append(fresh_states[i])
            _write_jsonl(log_paths[i], [])
            continue
        step, state_i, broken = found[i]
        aside = checkpoint.set_aside(ckpt_dirs[i], broken)
        if aside:
            print(f"warning: {tags[i]}: resuming from step {step}; the unreadable steps are "
                  f"moved to {aside}", file=sys.stderr)
        if step > first_chunk:
            try:
                state_i = checkpoint.restore(ckpt_dirs[i], template, first_chunk)[0]
            except Exception as err:  # noqa: BLE001 - not kept, or unreadable: the same answer
                raise CheckpointError(
                    f"{tags[i]} is at chunk {step} and keeps no readable checkpoint at chunk "
                    f"{first_chunk}, where the other seeds are: resume the seeds apart") from err
            print(f"note: {tags[i]}: resuming at chunk {first_chunk} with the other seeds "
                  f"(it had reached {step})", file=sys.stderr)
        states.append(state_i)
        _write_jsonl(log_paths[i], [r for r in read_jsonl(log_paths[i])
                                    if r["chunk"] < first_chunk])
    for out_dir, saved in zip(out_dirs, saved_configs, strict=True):
        with open(os.path.join(out_dir, "config.json"), "w") as f:
            f.write(dumps(saved, indent=2))
    state = _stack(states) if stacked else states[0]
    eval_env_params = env_params
    if seed_mesh is not None:
        state = shard_seeds(state, seed_mesh)
        teacher_params = None if teacher_params is None else shard_seeds(teacher_params,
                                                                          seed_mesh)
        env_params = jax.device_put(env_params, replicated(seed_mesh))

    # Seeds are scored one after another: batching several seeds' episodes would make one
    # evaluation batch S times the task's own (see make_evaluate's block_size).
    evaluate = jax.jit(make_run_evaluate(trainer))
    eval_chunks = {round(f * base.num_chunks) - 1: f for f in base.eval_fracs}
    results = [read_evals(path) for path in log_paths]

    steps_per_chunk = base.updates_per_chunk * base.steps_per_update
    bar = tqdm(
        total=base.num_updates * base.steps_per_update * num,
        initial=first_chunk * steps_per_chunk * num,
        unit="step", unit_scale=True, disable=not progress,
        desc=label if not stacked else f"{label} x{num} seeds",
        file=sys.stderr, dynamic_ncols=True,
    )
    vmapped: dict[int, Any] = {}

    def chunk_fn(chunk: int) -> Any:
        fn = trainer.chunk(chunk)
        if not stacked:
            return fn
        if id(fn) not in vmapped:
            vmapped[id(fn)] = jax.jit(jax.vmap(fn, in_axes=(0, None, 0)))
        return vmapped[id(fn)]

    def enter_phase(state: Any, chunk: int) -> Any:
        if not stacked:
            return trainer.enter_phase(state, chunk)
        return jax.vmap(lambda s: trainer.enter_phase(s, chunk))(state)

    last_chunk = base.num_chunks
    if max_chunks is not None:
        last_chunk = min(last_chunk, first_chunk + max_chunks)
    for chunk in range(first_chunk, last_chunk):
        state = enter_phase(state, chunk)
        kind, _, _ = base.phase_of_chunk(chunk)
        t0 = time.perf_counter()
        first_update = int(jax.device_get(state.update).reshape(-1)[0])
        state, metrics = chunk_fn(chunk)(state, env_params, teacher_params)
        metrics = jax.device_get(metrics)
        seconds = time.perf_counter() - t0
        per_seed = [_slice(metrics, i) for i in range(num)] if stacked else [metrics]
        for i, m in enumerate(per_seed):
            bad = pop_nonfinite(m)
            if bad:
                bar.close()
                raise NonFiniteError(nonfinite_message(tags[i], bad, chunk, base.num_chunks,
                                                       first_update))
        env_steps = (chunk + 1) * steps_per_chunk
        states_now = [_slice(state, i) for i in range(num)] if stacked else [state]
        if seed_mesh is not None:  # each seed's run to the host: evaluated and saved as alone
            states_now = jax.device_get(states_now)
        shown_all = []
        for i, (m, state_i) in enumerate(zip(per_seed, states_now, strict=True)):
            record = {
                "kind": "train", "chunk": chunk, "phase": kind, "update": int(state_i.update),
                "env_steps": env_steps, "seconds": seconds,
                "steps_per_second": steps_per_chunk / seconds, **chunk_record(m),
            }
            if stacked:
                record["seeds_together"] = num
                if seed_mesh is not None:
                    record["seed_devices"] = seed_mesh.shape[DATA]
            records = [record]
            if chunk in eval_chunks:
                t_eval = time.perf_counter()
                key = jax.random.fold_in(jax.random.PRNGKey(configs[i].seed + 1), chunk)
                ev = summarize(evaluate(state_i.params, eval_env_params, key))
                frac = eval_chunks[chunk]
                records.append({"kind": "eval", "chunk": chunk, "frac": frac,
                                "env_steps": env_steps, "split": base.eval_split,
                                "seconds": time.perf_counter() - t_eval,
                                "metrics": sorted(ev), **ev})
                results[i][frac_label(frac)] = ev
            _append_jsonl(log_paths[i], records)
            checkpoint.save(ckpt_dirs[i], chunk + 1, state_i, state_i.params, saved_configs[i])
            shown = {k: record[k] for k in ("il_loss", *(f"train_{m}" for m in progress_metrics))
                     if k in record}
            if chunk in eval_chunks:
                last = results[i][frac_label(eval_chunks[chunk])]
                shown.update({f"val_{m}": last[m] for m in progress_metrics if m in last})
            shown_all.append(shown)
        bar.update(steps_per_chunk * num)
        # Several seeds: their mean.
        shown = {k: sum(s[k] for s in shown_all) / num for k in shown_all[0]
                 if all(s.get(k) is not None for s in shown_all)}
        bar.set_postfix({k: f"{v:.3f}" for k, v in shown.items()}, refresh=False)
        if (time_limit_s is not None and chunk + 1 < last_chunk
                and time.perf_counter() - t_call + seconds > time_limit_s):
            print(f"\n{label}: time limit {time_limit_s:.0f}s reached after chunk {chunk + 1} "
                  f"of {base.num_chunks}; run again to resume", file=sys.stderr)
            break
    bar.close()
    return results
