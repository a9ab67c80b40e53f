"""Markdown of a benchmark report (the JSON that ``experiments/bench.py`` writes).

Kept apart from the measuring so that a report is rendered from its JSON alone: this module
imports neither JAX nor the library and reads nothing but the report's rows, older reports'
rows included. A change of layout can therefore be checked against the committed
``results/bench/*.json`` and the ``.md`` beside each without a device (the bench's tests do),
and ``python experiments/bench_report.py results/bench/<name>.json`` re-renders one.

A report is ``{"device", "backend", "jax", "command", "repeats", "env": [...], "train": [...],
"mpe": [...], "profile": [...], "cost": [...]}``; the rows' fields are described by the bench's
section functions (``bench_env``, ``bench_train``, ``bench_mpe``, ``bench_profile``,
``bench_cost``). A row ``{"error": ...}`` is a case that failed and is shown as such.
"""

from __future__ import annotations

import argparse
import json


def form(row: dict, dtype: bool = True) -> str:
    """A row's routine, with its compute dtype and conv form where not the defaults."""
    notes = [row["compute_dtype"]] if dtype and row.get("compute_dtype", "float32") != "float32" \
        else []
    if row.get("conv_impl", "auto") != "auto":
        notes.append(f"{row['conv_impl']} convs")
    return row["routine"] + (f" ({', '.join(notes)})" if notes else "")


def brief(row: dict) -> str:
    """One line of progress for a timed row: its frames/s and compile time, or its error."""
    if "error" in row:
        return row["error"]
    return f"{row['frames_per_s']:,.0f} frames/s (compile {row['compile_s']:.1f}s)"


def mb(x: float | None) -> str:
    """Bytes as whole MiB, ``-`` where unknown."""
    return "-" if x is None else f"{x / 2**20:,.0f}"


def _value(r: dict, key: str, fmt: str) -> str:
    return "-" if r.get(key) is None else format(r[key], fmt)


def _share(r: dict, key: str) -> str:
    """``r[key]`` as a share of the whole update's time."""
    return "-" if r.get(key) is None else f"{r[key] / r['update_s']:.0%}"


def env_lines(rows: list[dict]) -> list[str]:
    # Rows of the "tasks" section name their task; PointNav's rows name none.
    task = any("task" in r for r in rows)
    lines = ["## Environment (step + view, random actions)", "",
             ("| task " if task else "") + "| view | image | batch | frames/s | compile s | "
             "compiled MiB |", ("|---" if task else "") + "|---|---|---|---|---|---|"]
    for r in rows:
        head = (f"| {r.get('task', 'pointnav')} " if task else "") + \
            f"| {r['view']} | {r.get('image_size', '-')} | {r['batch']:,} | "
        if "error" in r:
            lines.append(head + f"failed: {r['error'][:80]} | | |")
            continue
        lines.append(head + f"{r['frames_per_s']:,.0f} | {r['compile_s']:.1f} | "
                     f"{mb(r['compiled_bytes'])} |")
    return lines + [""]


def mpe_lines(rows: list[dict]) -> list[str]:
    lines = ["## Predator-prey env: ours (MJX) vs JaxMARL MPE_simple_tag_v3", "",
             "| predators | batch | ours steps/s | JaxMARL steps/s | ratio ours / JaxMARL |",
             "|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['predators']} | {r['batch']:,} | failed: "
                         f"{r['error'][:80]} | | |")
            continue
        lines.append(f"| {r['predators']} | {r['batch']:,} | {r['ours_steps_per_s']:,.0f} | "
                     f"{r['jaxmarl_steps_per_s']:,.0f} | {r['ratio']:.2f} |")
    return lines + [""]


def train_lines(rows: list[dict]) -> list[str]:
    lines = ["## Training end to end (env frames/s; compile excluded)", "",
             "| routine | view | image | devices | envs x steps | frames/s | scaling eff. | "
             "compile s | compiled MiB | process peak MiB so far |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['routine']} | | {r['image_size']} | {r['devices']} | | "
                         f"failed: {r['error'][:80]} | | | | |")
            continue
        eff = r.get("scaling_efficiency")
        lines.append(f"| {form(r)} | {r['view']} | {r['image_size']} | {r['devices']} | "
                     f"{r['num_envs']:,} x {r['rollout_len']} | {r['frames_per_s']:,.0f} | "
                     f"{'-' if eff is None else f'{eff:.2f}'} | "
                     f"{r['compile_s']:.1f} | {mb(r['compiled_bytes'])} | "
                     f"{mb(r.get('peak_bytes'))} |")
    return lines + [""]


def profile_lines(rows: list[dict]) -> list[str]:
    """The profile table: each piece of an update timed on its own (rows with ``learn_s``), or
    for reports written before the pieces were timed apart, :func:`split_profile_lines`."""
    if not any("learn_s" in r for r in rows):
        return split_profile_lines(rows)
    lines = ["## Profile of one training update", "",
             "Each piece of an update compiled and timed on its own, as the trainer runs it: "
             "`collect` (`Trainer.collect`: the rollout's env steps, views, policy and teacher "
             "forwards, and the batch with its advantages), `learn` (`Trainer.learn` on that "
             "batch: every epoch's minibatch gradients and optimiser steps) and one minibatch "
             "gradient of `Trainer.loss_fn`, beside the whole update (a jitted chunk of "
             "updates, per update). Shares are of the whole update's time; collect + learn "
             "need not add up to 100%, since XLA compiles and schedules the pieces apart. "
             "`grads` is one minibatch gradient timed alone times the gradients an update "
             "takes, an estimate (inside learn they run in one compiled loop). FLOPs and "
             "bytes are XLA's cost analysis of the unoptimised HLO of one policy forward (and "
             "teacher action) and one minibatch gradient, scaled by how often an update runs "
             "them (bytes are traffic before fusion, an upper bound).", "",
             "| routine | compute | envs x steps | frames/s | update s | collect | learn | "
             "collect + learn | grads | GFLOP/step | rollout TFLOP/s | grad TFLOP/s | "
             "grad TB/s | grad FLOP/byte |", "|" + "---|" * 14]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['routine']} | {r['compute_dtype']} | failed: "
                         f"{r['error'][:80]} |" + " |" * 11)
            continue
        r = {**r, "pieces_s": r["collect_s"] + r["learn_s"],
             "grads_s": r["grad_s"] * r["grads_per_update"]}
        gflop = None if "flops_per_step" not in r else r["flops_per_step"] / 1e9
        lines.append(
            f"| {form(r, dtype=False)} | {r['compute_dtype']} | {r['num_envs']:,} x "
            f"{r['rollout_len']} | {r['frames_per_s']:,.0f} | {r['update_s']:.3f} | "
            f"{_share(r, 'collect_s')} | {_share(r, 'learn_s')} | {_share(r, 'pieces_s')} | "
            f"{_share(r, 'grads_s')} | {'-' if gflop is None else f'{gflop:.3f}'} | "
            f"{_value(r, 'rollout_tflops', '.1f')} | {_value(r, 'grad_tflops', '.1f')} | "
            f"{_value(r, 'grad_tb_per_s', '.2f')} | {_value(r, 'grad_flops_per_byte', '.0f')} |")
    return lines + [""]


def split_profile_lines(rows: list[dict]) -> list[str]:
    """The profile table of reports whose rows timed the rollout and took SGD as the rest of
    the update (``sgd_s = update_s - rollout_s``)."""
    lines = ["## Profile of one training update", "",
             "Time per update split into the rollout (env step + view + policy forward) "
             "and SGD (everything else); `grads` is the minibatch gradients alone. FLOPs "
             "and bytes are XLA's cost analysis of the unoptimised HLO of one policy "
             "forward and one minibatch gradient, scaled by how often an update runs them "
             "(bytes are traffic before fusion, an upper bound).", "",
             "| routine | compute | envs x steps | frames/s | update s | rollout | SGD | "
             "of which grads | GFLOP/step | rollout TFLOP/s | grad TFLOP/s | grad TB/s | "
             "grad FLOP/byte |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    legacy = False
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['routine']} | {r['compute_dtype']} | failed: "
                         f"{r['error'][:80]} |" + " |" * 10)
            continue
        u = r["update_s"]
        if r.get("flops_from") != "hlo" and "encode_chunks" not in r:
            # Counted from the compiled executable: on a GPU that misses every cuDNN/cuBLAS
            # call, so the counts are not shown.
            legacy = True
            r = {k: v for k, v in r.items() if "flops" not in k and "tb_per_s" not in k}
        gflop = None if "flops_per_step" not in r else r["flops_per_step"] / 1e9
        lines.append(
            f"| {form(r, dtype=False)} | {r['compute_dtype']} | {r['num_envs']:,} x "
            f"{r['rollout_len']} | {r['frames_per_s']:,.0f} | {u:.3f} | "
            f"{r['rollout_s'] / u:.0%} | {r['sgd_s'] / u:.0%} | {r['sgd_grad_s'] / u:.0%} | "
            f"{'-' if gflop is None else f'{gflop:.3f}'} | "
            f"{_value(r, 'rollout_tflops', '.1f')} | {_value(r, 'grad_tflops', '.1f')} | "
            f"{_value(r, 'grad_tb_per_s', '.2f')} | {_value(r, 'grad_flops_per_byte', '.0f')} |")
    if legacy:
        lines += ["", "Rows without FLOP counts were profiled by a bench.py that counted "
                  "the compiled executable, which on a GPU leaves out the convolutions and "
                  "matmuls that cuDNN and cuBLAS run; the cost section gives the counts."]
    return lines + [""]


def cost_lines(rows: list[dict]) -> list[str]:
    # The target rates are the ones the rows were costed at.
    names = list(next((r["tflops_at"] for r in rows if "tflops_at" in r), {}))
    memory = any("chunk_compiled_bytes" in r for r in rows)
    lines = ["## FLOPs per env step of training (XLA cost analysis, nothing run)", "",
             "Networks, teacher view and losses of one update over its env steps; the "
             "env step, the learner's view and the optimiser are not counted, and the "
             "GRU's scan inside the gradient counts one step, so these are lower bounds. "
             "The last columns are the FLOP/s a training rate would take.", "",
             "| routine | view | image | compute | envs x steps | rollout GFLOP/step | "
             "SGD GFLOP/step | GFLOP/step | "
             + " | ".join(f"TFLOP/s at {n}" for n in names) + " |"
             + (" encode chunks | chunk MiB (XLA estimate) |" if memory else ""),
             "|" + "---|" * (8 + len(names) + 2 * memory)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['routine']} | | | {r['compute_dtype']} | failed: "
                         f"{r['error'][:80]} |" + " |" * (3 + len(names) + 2 * memory))
            continue
        image = "-" if r["view"] == "grid" else r["image_size"]
        lines.append(
            f"| {r['routine']} | {r['view']} | {image} | {r['compute_dtype']} | "
            f"{r['num_envs']:,} x {r['rollout_len']} | "
            f"{r['rollout_flops_per_step'] / 1e9:.3f} | {r['sgd_flops_per_step'] / 1e9:.3f} | "
            f"{r['flops_per_step'] / 1e9:.3f} | "
            + " | ".join(f"{r['tflops_at'][n]:,.1f}" for n in names) + " |"
            + (f" {r.get('encode_chunks', 1)} | {mb(r.get('chunk_compiled_bytes'))} |"
               if memory else ""))
    return lines + [""]


def env_share_lines(rows: list[dict]) -> list[str]:
    """The env's part of the rollout, for profile rows that timed it (``step_s``): the
    update's envs and steps with random actions, the step alone and the step with the
    routine's view, each as seconds and as a share of ``collect``. Empty where no row did."""
    rows = [r for r in rows if "step_s" in r]
    if not rows:
        return []
    lines = ["## The env inside the rollout", "",
             "The update's envs and rollout steps run alone with random actions, each in its "
             "own jitted scan: the env step (dynamics, rules and rewards; for the MJX tasks the "
             "physics) and the step with the routine's view, beside `collect`, the whole "
             "rollout with the policy (and teacher) forwards. Shares are of `collect`.", "",
             "| routine | view | envs x steps | collect s | step s | step + view s | step | "
             "step + view |", "|" + "---|" * 8]
    for r in rows:
        c = r["collect_s"]
        lines.append(
            f"| {r['routine']} | {r['view']} | {r['num_envs']:,} x {r['rollout_len']} | "
            f"{c:.4f} | {r['step_s']:.4f} | {r['step_view_s']:.4f} | {r['step_s'] / c:.0%} | "
            f"{r['step_view_s'] / c:.0%} |")
    return lines + [""]


def profile_and_env_lines(rows: list[dict]) -> list[str]:
    """:func:`profile_lines`, then :func:`env_share_lines` where the rows timed the env."""
    return profile_lines(rows) + env_share_lines(rows)


SECTIONS = {"env": env_lines, "mpe": mpe_lines, "train": train_lines,
            "profile": profile_and_env_lines, "cost": cost_lines}


def markdown(report: dict) -> str:
    """The report as markdown: a header with the device, jax version and command, then one
    table per non-empty section, in the order of :data:`SECTIONS`."""
    timed = any(report.get(k) for k in ("env", "train", "mpe", "profile"))
    lines = [f"# Benchmark on {report['device']}", "",
             f"jax {report['jax']}, {report['backend']}; command: `{report['command']}`"
             + (f"; median of {report['repeats']} calls after a warm-up." if timed else "."),
             ""]
    for name, section in SECTIONS.items():
        if report.get(name):
            lines += section(report[name])
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Render a benchmark report's JSON as markdown.")
    p.add_argument("json", help="a report written by experiments/bench.py")
    p.add_argument("--write", action="store_true",
                   help="write the markdown beside the JSON (.md) instead of printing it")
    args = p.parse_args(argv)
    with open(args.json) as f:
        text = markdown(json.load(f))
    if not args.write:
        print(text)
        return
    with open(args.json.removesuffix(".json") + ".md", "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
