"""The host loop: jitted chunks of updates with a progress bar, JSONL metrics, evaluation on the
fixed episodes at chosen fractions of the budget, and Orbax checkpoints after every chunk, from
which an interrupted run resumes exactly."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import jax
from jax.sharding import Mesh
from tqdm import tqdm

from g2p_envs.core import Env
from g2p_jax import checkpoint
from g2p_jax.errors import ConfigMismatchError, NonFiniteError
from g2p_jax.evaluate import make_evaluate, summarize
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


def _read_jsonl(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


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


def _normalized(config: TrainConfig) -> dict:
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
    t_call = time.perf_counter()
    os.makedirs(out_dir, exist_ok=True)
    ckpt_dir = os.path.join(out_dir, "checkpoints")
    log_path = os.path.join(out_dir, "metrics.jsonl")
    trainer = Trainer(config, env, teacher, mesh=mesh)
    teacher_params = None if teacher is None else trainer.replicate(teacher.params)
    env_params = trainer.replicate(env_params)
    saved_config = {"train": config.to_dict(), "net": config.net.to_dict(), "view": config.view,
                    "routine": config.routine, **(run_info or {})}

    state = trainer.init(jax.random.PRNGKey(config.seed), env_params)
    first_chunk = 0
    found = None
    if resume:
        def read(step: int) -> Any:
            # The config is compared before the state is restored: a run of another size
            # (e.g. other --num-envs) has arrays of other shapes, which would fail less clearly.
            # Through from_dict first, so a config saved before a field existed reads with that
            # field's default (a run resumes across library versions that only add options).
            stored = _normalized(TrainConfig.from_dict(checkpoint.read_config(ckpt_dir, step)
                                                       ["train"]))
            differ = config_differences(stored, _normalized(config))
            if differ:
                raise ConfigMismatchError(
                    f"{out_dir} holds a run with another config ({'; '.join(differ[:3])}"
                    f"{'; ...' if len(differ) > 3 else ''}); delete it (the experiment "
                    "scripts' --fresh) or write elsewhere")
            return checkpoint.restore(ckpt_dir, state, step)[0]

        found = checkpoint.newest_readable(ckpt_dir, read)
    if found is not None:
        first_chunk, state, broken = found
        aside = checkpoint.set_aside(ckpt_dir, broken)
        if aside:
            print(f"warning: resuming from step {first_chunk}; the unreadable steps are moved "
                  f"to {aside}", file=sys.stderr)
        records = [r for r in _read_jsonl(log_path) if r["chunk"] < first_chunk]
        _write_jsonl(log_path, records)
    else:
        if os.path.isdir(ckpt_dir) and not resume:
            raise FileExistsError(f"{ckpt_dir} exists; remove it or resume")
        _write_jsonl(log_path, [])
    with open(os.path.join(out_dir, "config.json"), "w") as f:
        f.write(dumps(saved_config, indent=2))

    evaluate = jax.jit(make_run_evaluate(trainer))
    eval_chunks = {round(f * config.num_chunks) - 1: f for f in config.eval_fracs}
    results = {}
    for r in _read_jsonl(log_path):
        if r["kind"] == "eval":
            results[frac_label(r["frac"])] = {k: r[k] for k in r["metrics"]}

    bar = tqdm(
        total=config.num_updates * config.steps_per_update,
        initial=first_chunk * config.updates_per_chunk * config.steps_per_update,
        unit="step", unit_scale=True, disable=not progress, desc=name or config.routine,
        file=sys.stderr, dynamic_ncols=True,
    )
    last_chunk = config.num_chunks
    if max_chunks is not None:
        last_chunk = min(last_chunk, first_chunk + max_chunks)
    for chunk in range(first_chunk, last_chunk):
        state = trainer.enter_phase(state, chunk)
        kind, _, _ = config.phase_of_chunk(chunk)
        fn = trainer.chunk(chunk)
        t0 = time.perf_counter()
        first_update = int(state.update)
        state, metrics = fn(state, env_params, teacher_params)
        metrics = jax.device_get(metrics)
        seconds = time.perf_counter() - t0
        bad = pop_nonfinite(metrics)
        if bad:
            bar.close()
            raise NonFiniteError(nonfinite_message(name or config.routine, bad, chunk,
                                                   config.num_chunks, first_update))
        env_steps = (chunk + 1) * config.updates_per_chunk * config.steps_per_update
        record = {
            "kind": "train", "chunk": chunk, "phase": kind, "update": int(state.update),
            "env_steps": env_steps, "seconds": seconds,
            "steps_per_second": config.updates_per_chunk * config.steps_per_update / seconds,
            **chunk_record(metrics),
        }
        records = [record]
        if chunk in eval_chunks:
            t0 = time.perf_counter()
            key = jax.random.fold_in(jax.random.PRNGKey(config.seed + 1), chunk)
            ev = summarize(evaluate(state.params, env_params, key))
            frac = eval_chunks[chunk]
            records.append({"kind": "eval", "chunk": chunk, "frac": frac, "env_steps": env_steps,
                            "split": config.eval_split, "seconds": time.perf_counter() - t0,
                            "metrics": sorted(ev), **ev})
            results[frac_label(frac)] = ev
        _append_jsonl(log_path, records)
        checkpoint.save(ckpt_dir, chunk + 1, state, state.params, saved_config)
        bar.update(config.updates_per_chunk * config.steps_per_update)
        shown = {k: record[k] for k in ("il_loss", *(f"train_{m}" for m in progress_metrics))
                 if k in record}
        if chunk in eval_chunks:
            last = results[frac_label(eval_chunks[chunk])]
            shown.update({f"val_{m}": last[m] for m in progress_metrics if m in last})
        bar.set_postfix({k: f"{v:.3f}" for k, v in shown.items() if v is not None},
                        refresh=False)
        if (time_limit_s is not None and chunk + 1 < last_chunk
                and time.perf_counter() - t_call + seconds > time_limit_s):
            print(f"\n{name or config.routine}: time limit {time_limit_s:.0f}s reached after "
                  f"chunk {chunk + 1} of {config.num_chunks}; run again to resume", file=sys.stderr)
            break
    bar.close()
    return results
