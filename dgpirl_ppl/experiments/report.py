"""Figures and tables from a results file: the paper's Figures 2-4, 6, 7 and its numbers.

For each world kind and size in the results:

* ``evd_<world><size>.png``: training and transfer EVD against the number of
  demonstrations, mean and ±1 std band across seeds (Figures 3, 6, 7a);
* ``rewards_<world><size>.png``: the true reward next to every method's learned
  reward for one seed and demonstration count (Figures 2 and 4);
* ``speeding_<world><size>.png`` (highway): a box plot across seeds of the
  probability of speeding near police (Figure 7b);
* ``results.md`` (markdown tables) and ``summary.csv`` (the :func:`aggregate`
  rows) for all of them.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import plotting
from .protocol import make_world
from .results import load_results

__all__ = ["DISPLAY_NAMES", "aggregate", "display_scaled", "markdown_table", "report"]

#: How the paper writes the methods' names.
DISPLAY_NAMES = {
    "maxent": "MaxEnt",
    "gpirl": "GPIRL",
    "dgpirl": "DGP-IRL",
    "mmp": "MMP",
    "mwal": "MWAL",
    "learch": "LEARCH",
}
_WORLD_NAMES = {"objectworld": "object world", "binaryworld": "binary world", "highway": "highway"}


def display_scaled(reward: Any, truth: Any) -> np.ndarray:
    """A learned reward mapped affinely onto the true reward's range, for drawing.

    IRL identifies a reward only up to shift and positive scale (neither
    changes the optimal policy), so maps share one colour scale this way.

    Args:
        reward: (S,) learned reward.
        truth: (S,) true reward.

    Returns:
        (S,) ``lo + (r - min r) / (max r - min r) * (hi - lo)`` with ``lo, hi``
        the truth's range (the middle of that range if ``r`` is flat).
    """
    r = np.asarray(reward, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    lo, hi = float(t.min()), float(t.max())
    span = float(np.ptp(r)) if r.size else 0.0
    if not np.isfinite(span) or span <= 0 or hi <= lo:
        return np.full_like(r, 0.5 * (lo + hi))
    return lo + (r - r.min()) / span * (hi - lo)


def _name(method: str) -> str:
    return DISPLAY_NAMES.get(method, method)


def _rows(results: str | os.PathLike | Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    if isinstance(results, str | os.PathLike):
        rows = load_results(results)
    else:
        rows = [dict(r) for r in results]
    rows = [r for r in rows if "error" not in r]
    if not rows:
        raise ValueError("results: no finished rows to report")
    return rows


def _groups(rows: Sequence[Mapping[str, Any]]) -> dict[tuple[str, int], list[Mapping[str, Any]]]:
    out: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for r in rows:
        out.setdefault((r["world"], int(r["size"])), []).append(r)
    return out


def _methods(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["method"] for r in rows))


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    vals = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not vals:
        return None, None
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
    return float(np.mean(vals)), std


def aggregate(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Mean ± standard deviation over seeds per (world, size, method, demos).

    The transfer EVD of a row is its mean over its transfer worlds; the
    standard deviation is across seeds (``ddof=1``; 0 for one seed). Rows with
    an ``error`` are left out.

    Args:
        rows: result rows, as :func:`run_setting` returns them or
            :func:`load_results` reads them.

    Returns:
        One dict per group, in first-seen order of worlds and methods and
        increasing demos: ``world``, ``size``, ``method``, ``demos``, ``runs``,
        and ``<metric>_mean`` / ``<metric>_std`` for ``evd_train``,
        ``evd_transfer``, ``seconds``, ``speeding_prob`` and
        ``speeding_prob_expert`` (``None`` where not measured).
    """
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for row in rows:
        if "error" in row:
            continue
        groups.setdefault(
            (row["world"], int(row["size"]), row["method"], int(row["demos"])), []
        ).append(row)
    order = {}
    for w, s, m, _ in groups:
        order.setdefault((w, s), len(order))
        order.setdefault((w, s, m), len(order))
    out = []
    for (w, s, m, n), rs in sorted(
        groups.items(), key=lambda kv: (order[kv[0][:2]], order[kv[0][:3]], kv[0][3])
    ):
        seeds = {int(r["seed"]) for r in rs}
        entry: dict[str, Any] = dict(world=w, size=s, method=m, demos=n, runs=len(seeds))
        metrics = dict(
            evd_train=[r.get("evd_train") for r in rs],
            evd_transfer=[
                np.mean(r["evd_transfer"]) if r.get("evd_transfer") else None for r in rs
            ],
            seconds=[r.get("seconds") for r in rs],
            speeding_prob=[r.get("speeding_prob") for r in rs],
            speeding_prob_expert=[r.get("speeding_prob_expert") for r in rs],
        )
        for name, vals in metrics.items():
            entry[f"{name}_mean"], entry[f"{name}_std"] = _mean_std(vals)
        out.append(entry)
    return out


def _fmt(mean: float | None, std: float | None, digits: int = 2) -> str:
    if mean is None:
        return "–"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def markdown_table(results: str | os.PathLike | Iterable[Mapping[str, Any]]) -> str:
    """Markdown tables of mean ± std over seeds, one section per world and size.

    Cells read ``training EVD (transfer EVD)``; a second table gives the mean
    fitting seconds and, on the highway, a third the probability of speeding.

    Args:
        results: a JSONL results file or its rows.

    Returns:
        The markdown text.
    """
    rows = _rows(results)
    summary = aggregate(rows)
    parts = []
    for (world, size), grp in _groups(rows).items():
        methods = _methods(grp)
        cells = {
            (s["method"], s["demos"]): s
            for s in summary
            if s["world"] == world and s["size"] == size
        }
        demos = sorted({n for _, n in cells})
        seeds = sorted({int(r["seed"]) for r in grp})
        header = "| demos | " + " | ".join(_name(m) for m in methods) + " |"
        rule = "|---" * (len(methods) + 1) + "|"
        parts.append(
            f"### {_WORLD_NAMES.get(world, world)} {size} "
            f"({len(seeds)} seeds; training EVD (transfer EVD), mean ± std)\n"
        )
        parts += [header, rule]
        for n in demos:
            line = [str(n)]
            for m in methods:
                s = cells.get((m, n))
                if s is None:
                    line.append("")
                    continue
                text = _fmt(s["evd_train_mean"], s["evd_train_std"])
                if s["evd_transfer_mean"] is not None:
                    text += f" ({_fmt(s['evd_transfer_mean'], s['evd_transfer_std'])})"
                line.append(text)
            parts.append("| " + " | ".join(line) + " |")
        parts += ["", "Fitting seconds (mean):", "", header, rule]
        for n in demos:
            vals = [cells.get((m, n)) for m in methods]
            parts.append(
                f"| {n} | "
                + " | ".join("" if s is None else f"{s['seconds_mean']:.1f}" for s in vals)
                + " |"
            )
        if any(r.get("speeding_prob") is not None for r in grp):
            parts += [
                "",
                "Probability of speeding near police (mean ± std; expert: "
                "the true reward's greedy policy):",
                "",
                header[:-1] + "| expert |",
                rule + "---|",
            ]
            for n in demos:
                vals = [cells.get((m, n)) for m in methods]
                expert = next((s for s in vals if s is not None), None)
                line = [
                    "" if s is None else _fmt(s["speeding_prob_mean"], s["speeding_prob_std"], 3)
                    for s in vals
                ]
                line.append(
                    _fmt(expert["speeding_prob_expert_mean"], expert["speeding_prob_expert_std"], 3)
                    if expert
                    else ""
                )
                parts.append(f"| {n} | " + " | ".join(line) + " |")
        parts += ["", audit_line(grp), ""]
    return "\n".join(parts)


def audit_line(rows: Sequence[Mapping[str, Any]]) -> str:
    """One sentence: how many runs had rejected steps or non-finite rewards/EVDs.

    Rows written before the audit fields existed count as unknown.
    """
    known = [r for r in rows if "rejected_steps" in r]
    rejected = [r for r in known if r["rejected_steps"]]
    nonfinite = [r for r in known if r["nonfinite"]]
    text = (
        f"NaN audit: {len(rejected)} of {len(known)} runs had rejected (non-finite) steps, "
        f"{len(nonfinite)} a non-finite reward or EVD"
    )
    if len(known) < len(rows):
        text += f" ({len(rows) - len(known)} rows predate the audit)"
    worst = sorted(rejected, key=lambda r: -r["rejected_steps"])[:3]
    if worst:
        text += "; most rejected: " + ", ".join(
            f"{r['method']} N={r['demos']} seed={r['seed']} ({r['rejected_steps']})" for r in worst
        )
    return text + "."


def _evd_figure(world: str, size: int, summary: Sequence[Mapping[str, Any]], methods):
    from matplotlib.figure import Figure

    entries = [s for s in summary if s["world"] == world and s["size"] == size]
    has_transfer = any(s["evd_transfer_mean"] is not None for s in entries)
    panels = [("evd_train", "training")] + ([("evd_transfer", "transfer")] if has_transfer else [])
    fig = Figure(figsize=(5.0 * len(panels), 3.8), layout="constrained")
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    colors = {_name(m): plotting.PALETTE[i % len(plotting.PALETTE)] for i, m in enumerate(methods)}
    for ax, (metric, title) in zip(axes, panels, strict=True):
        curves = {}
        for m in methods:
            pts = [s for s in entries if s["method"] == m and s[f"{metric}_mean"] is not None]
            if pts:
                curves[_name(m)] = (
                    [s["demos"] for s in pts],
                    [s[f"{metric}_mean"] for s in pts],
                    [s[f"{metric}_std"] for s in pts],
                )
        plotting.plot_evd_curves(
            curves, ax, title=f"{_WORLD_NAMES.get(world, world)} {size}: {title}", colors=colors
        )
    return fig


def _pick(grp, seed: int | None, demos: int | None) -> tuple[int, int]:
    seeds = sorted({int(r["seed"]) for r in grp})
    seed = seeds[0] if seed is None else int(seed)
    counts = sorted({int(r["demos"]) for r in grp if int(r["seed"]) == seed})
    if not counts:
        raise ValueError(f"seed: no rows with seed {seed}; seeds present {seeds}")
    if demos is None:
        demos = counts[-1]
    elif int(demos) not in counts:
        raise ValueError(
            f"demos: no rows with {demos} demonstrations for seed {seed}; have {counts}"
        )
    return seed, int(demos)


def _reward_figure(world: str, size: int, grp, seed: int | None, demos: int | None):
    seed, demos = _pick(grp, seed, demos)
    chosen = [
        r
        for r in grp
        if int(r["seed"]) == seed and int(r["demos"]) == demos and r.get("reward") is not None
    ]
    if not chosen:
        return None
    w = make_world(world, size, seed, **(chosen[0].get("world_options") or {}))
    rewards = {"truth": w.reward}
    for r in chosen:
        rewards[_name(r["method"])] = display_scaled(r["reward"], w.reward)
    fig = plotting.plot_rewards(w, rewards, ncols=None if len(rewards) <= 4 else 4)
    if world == "highway":  # its panels carry their own titles
        return fig
    fig.suptitle(
        f"{_WORLD_NAMES.get(world, world)} {size}, seed {seed}, {demos} demonstrations "
        "(learned rewards rescaled to the truth's range)"
    )
    return fig


def _speeding_figure(world: str, size: int, grp, methods, demos: int | None):
    counts = sorted({int(r["demos"]) for r in grp if r.get("speeding_prob") is not None})
    if not counts:
        return None
    n = demos if demos in counts else (64 if 64 in counts else counts[-1])
    chosen = [r for r in grp if int(r["demos"]) == n and r.get("speeding_prob") is not None]
    values = {_name(m): [r["speeding_prob"] for r in chosen if r["method"] == m] for m in methods}
    values = {k: v for k, v in values.items() if v}
    expert = {int(r["seed"]): r["speeding_prob_expert"] for r in chosen}
    ax = plotting.plot_speeding(
        values, expert=list(expert.values()), title=f"highway {size}: {n} demonstrations"
    )
    return ax.figure


def report(
    results: str | os.PathLike | Iterable[Mapping[str, Any]],
    out: str | os.PathLike,
    *,
    seed: int | None = None,
    demos: int | None = None,
    speeding_demos: int | None = 64,
    dpi: int = 120,
) -> dict[str, Path]:
    """Write the figures and tables of a results file to ``out``.

    Args:
        results: a JSONL results file (from :func:`sweep`) or its rows.
        out: the output folder (created if missing).
        seed: the seed whose rewards are drawn (default the smallest).
        demos: the demonstration count whose rewards are drawn (default the largest).
        speeding_demos: the demonstration count of the speeding box plot
            (the paper's 64; the largest present if absent).
        dpi: the PNGs' resolution.

    Returns:
        ``{name: path}`` of the files written.
    """
    rows = _rows(results)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = aggregate(rows)
    written: dict[str, Path] = {}

    def save(fig, name: str) -> None:
        if fig is None:
            return
        path = out / name
        fig.savefig(path, dpi=dpi)
        written[name] = path

    for (world, size), grp in _groups(rows).items():
        tag = f"{world}{size}"
        methods = _methods(grp)
        save(_evd_figure(world, size, summary, methods), f"evd_{tag}.png")
        save(_reward_figure(world, size, grp, seed, demos), f"rewards_{tag}.png")
        if world == "highway":
            save(_speeding_figure(world, size, grp, methods, speeding_demos), f"speeding_{tag}.png")
    (out / "results.md").write_text(markdown_table(rows), encoding="utf-8")
    written["results.md"] = out / "results.md"
    with open(out / "summary.csv", "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=list(summary[0]))
        writer.writeheader()
        writer.writerows(summary)
    written["summary.csv"] = out / "summary.csv"
    return written
