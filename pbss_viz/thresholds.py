"""``pbss thresholds``: how a run's labels move with the metric's thresholds.

Each of ``pos_th``, ``rot_th`` and the score ``threshold`` is swept on its own, the others held at
the run's values; every point re-labels the saved trajectories with
:func:`pbss_engine.orchestration.run_folder.score_candidates` (no simulation) and counts candidates per outcome and
candidates whose outcome differs from the run's own labels. The result is a table (CSV, and rows
for printing) and a PNG with one panel per threshold.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.io.results import CandidateResult, count_outcomes
from pbss_engine.metric import MetricConfig, Outcome
from pbss_engine.orchestration.run_folder import score_candidates
from pbss_viz.palette import outcome_hex
from pbss_viz.replay import RunReplay

PARAMS = ("pos_th", "rot_th", "threshold")
OUTCOMES = ("good", "discovered", "bad", "fall", "unstable")


@dataclass(frozen=True)
class SweepRow:
    param: str
    value: float
    counts: dict[str, int]
    changed: int  # candidates whose outcome differs from the baseline's
    baseline: bool  # the run's own value


def sweep_values(metric: MetricConfig, param: str, points: int) -> np.ndarray:
    """The values tried for ``param``: ×1/8…×8 around pos_th and rot_th (log-spaced), the score
    threshold over [0.5, 0.99]; the run's own value is always included."""
    base = float(getattr(metric, param))
    if param in ("pos_th", "rot_th"):
        vals = base * np.geomspace(1 / 8, 8, points)
    elif param == "threshold":
        vals = np.linspace(0.5, min(0.99, metric.discovered_threshold), points)
    else:
        raise InputError(f"unknown threshold '{param}': choose one of {', '.join(PARAMS)}")
    return np.unique(np.append(vals, base))


def _metric_with(metric: MetricConfig, param: str, value: float) -> MetricConfig:
    if param == "threshold":
        return replace(metric, threshold=value, discovered_threshold=max(value, metric.discovered_threshold))
    kw: dict[str, Any] = {param: value}  # MetricConfig also holds a non-float field (extra)
    return replace(metric, **kw)


def changes(base: Sequence[CandidateResult], new: Sequence[CandidateResult]) -> dict[str, int]:
    """Candidates per ``old->new`` outcome change."""
    old = {r.candidate_id: r.outcome for r in base}
    out: dict[str, int] = {}
    for r in new:
        a = old.get(r.candidate_id)
        if a is not None and a is not r.outcome:
            k = f"{a.value}->{r.outcome.value}"
            out[k] = out.get(k, 0) + 1
    return out


def sweep(replay: RunReplay, *, params: Sequence[str] = PARAMS, points: int = 13) -> list[SweepRow]:
    """Outcome counts and changes at each swept value (baseline: the replay's metric)."""
    if points < 2:
        raise InputError(f"--points must be at least 2, got {points}")
    trajs = [t.trajectory for t in replay.trials]
    base = replay.results
    rows = []
    for p in params:
        for v in sweep_values(replay.metric, p, points):
            res = score_candidates(replay.candidates, trajs, _metric_with(replay.metric, p, float(v)))
            rows.append(SweepRow(p, float(v), count_outcomes(res), sum(changes(base, res).values()),
                                 bool(np.isclose(v, getattr(replay.metric, p)))))
    return rows


def write_table(rows: Sequence[SweepRow], path: Path | str) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["param", "value", *OUTCOMES, "changed", "baseline"])
        for r in rows:
            w.writerow([r.param, f"{r.value:.6g}", *(r.counts[o] for o in OUTCOMES), r.changed, int(r.baseline)])
    return p


def format_table(rows: Sequence[SweepRow]) -> list[str]:
    """Fixed-width lines for a terminal; the baseline rows are marked with ``*``."""
    head = f"{'param':10s} {'value':>10s} " + " ".join(f"{o:>10s}" for o in OUTCOMES) + f" {'changed':>8s}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.param:10s} {r.value:10.4g} " + " ".join(f"{r.counts[o]:10d}" for o in OUTCOMES)
                     + f" {r.changed:8d}" + (" *" if r.baseline else ""))
    return lines


def plot(rows: Sequence[SweepRow], path: Path | str, *, title: str = "") -> Path:
    """One panel per threshold: candidates per outcome (outcome colours) and changed candidates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    params = list(dict.fromkeys(r.param for r in rows))
    fig, axes = plt.subplots(1, len(params), figsize=(4.6 * len(params), 3.8), squeeze=False)
    colours = {o: outcome_hex(Outcome(o)) for o in OUTCOMES}
    colours["fall"] = "#8b1a1a"  # bad and fall are both "failed" red; fall darker to tell them apart
    for ax, p in zip(axes[0], params, strict=True):
        sel = [r for r in rows if r.param == p]
        x = np.array([r.value for r in sel])
        for o in OUTCOMES:
            ax.plot(x, [r.counts[o] for r in sel], "-o", ms=3, color=colours[o], label=o)
        ax.plot(x, [r.changed for r in sel], "--", color="#333333", label="changed")
        for r in sel:
            if r.baseline:
                ax.axvline(r.value, color="#777777", lw=0.8, ls=":")
        if p in ("pos_th", "rot_th"):
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel({"pos_th": "pos_th [m]", "rot_th": "rot_th", "threshold": "score threshold"}[p])
        ax.set_ylabel("candidates")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
