"""Learning-curve plots from the ``<routine>.metrics.jsonl`` files of a results folder; the
caller names the metrics and their axes (a task spec's headline metrics)."""

from __future__ import annotations

import glob
import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

from matplotlib.figure import Figure

from g2p_jax.stats import mean_ci

# The library routines' colours; a task's other runs bring theirs (``colours``).
COLOURS = {
    "expert": "black",
    "gridtopix": "tab:blue",
    "gridtopix_then_directpix": "tab:green",
    "directpix": "tab:red",
}


def load_records(path: str) -> list[dict]:
    """The records of a metrics file, with the nulls that stand for non-finite values (e.g.
    a chunk without finished episodes) read back as NaN."""
    def nan_for_null(record: dict) -> dict:
        return {k: float("nan") if v is None else v for k, v in record.items()}

    with open(path) as f:
        return [nan_for_null(json.loads(line)) for line in f if line.strip()]


def plot_learning_curves(results_dir: str, out_path: str, metrics: Sequence[str], *,
                         title: str = "",
                         ylims: Sequence[tuple[float, float] | None] | None = None,
                         labels: Sequence[str] | None = None,
                         colours: Mapping[str, str] | None = None) -> str:
    """One panel per evaluation metric key of ``metrics``: validation evaluations (markers)
    and training-episode means (``train_<key>``, thin lines) against environment steps, one
    colour per run (``colours`` by run name, then :data:`COLOURS`). ``ylims``: per metric,
    the y-axis limits or None (free, e.g. for rewards); default all free. ``labels``: per
    metric, its axis name (default the key). Returns ``out_path``."""
    ylims, labels, colours, fig, axes = _panels(metrics, ylims, labels, colours)
    files = sorted(glob.glob(os.path.join(results_dir, "*.metrics.jsonl")))
    budgets = []
    for i, path in enumerate(files):
        routine = os.path.basename(path)[: -len(".metrics.jsonl")]
        records = load_records(path)
        # Runs without a routine colour still draw both their lines in one colour.
        # (by the routine's name: "expert.seed1" is drawn as "expert" is).
        colour = colours.get(routine, colours.get(routine.split(".")[0], f"C{i}"))
        train = [r for r in records if r["kind"] == "train"]
        evals = [r for r in records if r["kind"] == "eval"]
        if train:
            budgets.append(train[-1]["env_steps"])
        for ax, metric in zip(axes[0], metrics, strict=True):
            xs = [r["env_steps"] for r in train if f"train_{metric}" in r]
            ys = [r[f"train_{metric}"] for r in train if f"train_{metric}" in r]
            ax.plot(xs, ys, color=colour, alpha=0.35, linewidth=1)
            ex = [r["env_steps"] for r in evals if metric in r]
            ey = [r[metric] for r in evals if metric in r]
            ax.plot(ex, ey, "o-", color=colour, label=routine, linewidth=2)
    return _finish(fig, axes, budgets, [f"{label} (val: markers, train episodes: faint)"
                                        for label in labels], ylims, title, out_path)


def plot_seed_bands(results_dir: str, runs: Mapping[str, Sequence[str]], out_path: str,
                    metrics: Sequence[str], *, title: str = "",
                    ylims: Sequence[tuple[float, float] | None] | None = None,
                    labels: Sequence[str] | None = None,
                    colours: Mapping[str, str] | None = None) -> str:
    """One panel per evaluation metric key of ``metrics``: for each routine of ``runs``
    (``{routine: [the result names of its seeds' runs]}``, each read from
    ``<results_dir>/<name>.metrics.jsonl``), the mean over seeds of its validation evaluations
    against environment steps, with the 95% t-interval as a band (none for one seed). Seeds
    are matched by evaluation point; a point that not every seed has reached is left out.
    Returns ``out_path``."""
    ylims, labels, colours, fig, axes = _panels(metrics, ylims, labels, colours)
    budgets = []
    for i, (routine, names) in enumerate(runs.items()):
        evals = []
        for name in names:
            path = os.path.join(results_dir, f"{name}.metrics.jsonl")
            if os.path.exists(path):
                evals.append({r["env_steps"]: r for r in load_records(path) if r["kind"] == "eval"})
        if not evals:
            continue
        steps = sorted(set.intersection(*(set(e) for e in evals)))
        if steps:
            budgets.append(steps[-1])
        colour = colours.get(routine, f"C{i}")
        for ax, metric in zip(axes[0], metrics, strict=True):
            stats = [mean_ci([e[x][metric] for e in evals]) for x in steps]
            means = [m for m, _ in stats]
            ax.plot(steps, means, "o-", color=colour, linewidth=2,
                    label=f"{routine} ({len(evals)} seed{'s' * (len(evals) > 1)})")
            if len(evals) > 1:
                ax.fill_between(steps, [m - h for m, h in stats], [m + h for m, h in stats],
                                color=colour, alpha=0.2, linewidth=0)
    return _finish(fig, axes, budgets, [f"val {label} (mean, 95% CI band)" for label in labels],
                   ylims, title, out_path)


def _panels(metrics: Sequence[str], ylims: Sequence[tuple[float, float] | None] | None,
            labels: Sequence[str] | None, colours: Mapping[str, str] | None):
    """The checked per-metric ``ylims`` and ``labels`` (defaults: free axes, the keys), the
    colours over :data:`COLOURS`, and a figure with one panel per metric."""
    if not metrics:
        raise ValueError("no metrics to plot")
    ylims = tuple(ylims) if ylims is not None else (None,) * len(metrics)
    labels = tuple(labels) if labels is not None else tuple(metrics)
    if not len(ylims) == len(labels) == len(metrics):
        raise ValueError("ylims and labels need one entry per metric")
    # A bare Figure (no pyplot): files only, on any backend, headless or in a notebook, without
    # switching the user's backend.
    fig = Figure(figsize=(5.5 * len(metrics), 4))
    axes = fig.subplots(1, len(metrics), squeeze=False)
    return ylims, labels, {**COLOURS, **(colours or {})}, fig, axes


def _finish(fig: Any, axes: Any, budgets: Sequence[int], ylabels: Sequence[str],
            ylims: Sequence[tuple[float, float] | None], title: str, out_path: str) -> str:
    """Axes, legend and title of a curves figure, saved to ``out_path`` (returned)."""
    # The expert may train for many times the pixel routines' budget; a log axis keeps both
    # readable.
    log_x = len(budgets) > 1 and max(budgets) > 3 * min(budgets)
    for ax, ylabel, ylim in zip(axes[0], ylabels, ylims, strict=True):
        if log_x:
            ax.set_xscale("log")
        ax.set_xlabel("environment steps" + (" (log scale)" if log_x else ""))
        ax.set_ylabel(ylabel)
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.grid(alpha=0.3)
    axes[0][0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    return out_path
