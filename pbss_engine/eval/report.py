"""The files of ``pbss eval``'s report: ``report.json``, ``report.md`` and the PNG plots
(matplotlib, imported only to draw). It reads :mod:`pbss_engine.eval.evaluate`'s results; the
evaluation never imports the report."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pbss_engine import __version__
from pbss_engine.errors import MissingDependencyError
from pbss_engine.eval.evaluate import ObjectEval, per_grasp_dict, report_dict
from pbss_engine.eval.similarity import SimilarityConfig
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.io.grasps import GraspSet, write_grasps_xml

DEFINITIONS = """\
## Definitions

- **Similarity** (Eq. 6): `S = Wt·max(0, 1 − td/max_dist) + Wr·(1 − rd)` between gripper poses in the
  object frame; `td` the distance between the pad midpoints, `rd` the rotation distance in [0, 1]
  ({rd}); q and −q are the same rotation and a half turn about the approach axis is the same grasp
  ({sym}). Per reference grasp the most similar grasp of the run (same mode: {same}); per object the
  mean. Wt {wt:g}, Wr {wr:g}, max_dist {md:g} mm.
- **Off-centring** (Section 5.3): the box the pads sweep as they close (pad width × pad height ×
  the open stroke, in the gripper frame); `d_left`, `d_right` are the distances each pad travels
  before it touches the nearest object point in the box; off-centring = `|d_left − d_right|`, which
  equals `|y_L + y_R|` (the object's extremes between the pads), twice the object's offset from the
  pad midpoint. Computed exactly on the mesh triangles clipped to the box.
- **Robustness**: the good grasps (a seeded sample) re-simulated under each perturbation, one at a
  time; a grasp holds when it is still labelled good or discovered; per grasp the worst perturbation.
- **Time per grasp** (Table 1): (sampling + scene − CoACD + simulation) / valid grasps (good +
  discovered); CoACD is reported apart because its result is cached per mesh.
"""


def _fmt(v: Any, spec: str = ".4f") -> str:
    return "–" if v is None else format(v, spec)


def write_markdown(evals: Sequence[ObjectEval], data: dict[str, Any], images: Sequence[str]) -> str:
    """The text of report.md."""
    sim, oc, rb, tp = data["similarity"], data["off_centring_mm"], data["robustness"], data["time_per_grasp_s"]
    d = sim["definition"]
    lines = ["# PBSS evaluation", ""]
    lines += ["| object | grasps | similarity | off-centring mean [mm] | median [mm] | robustness | s / valid grasp | CoACD [s] |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for e in evals:
        s = sim["objects"].get(e.name, {})
        o = oc["objects"][e.name]
        r = rb["objects"].get(e.name, {})
        t = tp["objects"][e.name]
        rob = "–" if r.get("fraction") is None else f"{100 * r['fraction']:.1f} % of {r['grasps']}"
        lines.append(
            f"| {e.name} | {len(e.grasps)} | {_fmt(s.get('mean'))} | {_fmt(o['mean'], '.3f')} | {_fmt(o['median'], '.3f')} "
            f"| {rob} | {_fmt(t['per_valid_grasp'])} | {t['coacd_s']:.2f}{' (cached)' if t['coacd_cached'] else ''} |"
        )
    ro = rb["overall"]
    rob_all = "–" if ro.get("fraction") is None else f"{100 * ro['fraction']:.1f} % of {ro['grasps']}"
    lines.append(
        f"| **overall** | {sum(len(e.grasps) for e in evals)} | {_fmt(sim['overall']['mean_of_objects'])} "
        f"| {_fmt(oc['overall']['mean'], '.3f')} | {_fmt(oc['overall']['median'], '.3f')} | {rob_all} "
        f"| {_fmt(tp['overall']['per_valid_grasp'])} | {tp['overall']['coacd_s']:.2f} |"
    )
    lines.append("")
    refs = [(n, v) for n, v in sim["objects"].items()]
    if refs:
        lines += ["## Similarity", "", "| object | references | from | mean | unmatched |", "|---|---:|---|---:|---:|"]
        lines += [f"| {n} | {v['references']} | {v['reference']} | {_fmt(v['mean'])} | {v['unmatched']} |" for n, v in refs]
        lines.append("")
    if rb["objects"]:
        names = rb["perturbations"]
        lines += ["## Robustness (fraction that still holds)", "",
                  "| object | grasps | " + " | ".join(names) + " | all |", "|---|---:|" + "---:|" * (len(names) + 1)]
        for n, v in rb["objects"].items():
            cells = " | ".join(_fmt(v["per_perturbation"].get(k), ".3f") for k in names)
            lines.append(f"| {n} | {v['grasps']} | {cells} | {_fmt(v['fraction'], '.3f')} |")
        cells = " | ".join(_fmt(ro["per_perturbation"].get(k), ".3f") for k in names)
        lines.append(f"| **overall** | {ro['grasps']} | {cells} | {_fmt(ro['fraction'], '.3f')} |")
        lines.append("")
    stages = ("sampling", "scene", "simulation", "scoring", "export")
    lines += ["## Time per valid grasp [s], by stage", "",
              "| object | valid | " + " | ".join(stages) + " | Table 1 | core·s | workers |",
              "|---|---:|" + "---:|" * (len(stages) + 3)]
    for n, t in tp["objects"].items():
        cells = " | ".join(_fmt(t["per_stage_per_valid_grasp"].get(k), ".5f") for k in stages)
        lines.append(f"| {n} | {t['valid_grasps']} | {cells} | {_fmt(t['per_valid_grasp'], '.5f')} "
                     f"| {_fmt(t['core_seconds_per_valid_grasp'], '.5f')} | {t['workers']} |")
    lines.append("")
    lines.append(DEFINITIONS.format(
        rd="geodesic angle / π" if d["rotation_distance"] == "angle" else "1 − |q·q'|",
        sym="on" if d["symmetric"] else "off", same="yes" if d["same_mode"] else "no",
        wt=d["w_t"], wr=d["w_r"], md=d["max_dist_m"] * 1000,
    ))
    if images:
        lines += ["## Plots", ""] + [f"![{Path(i).stem}]({i})" for i in images] + [""]
    return "\n".join(lines)


def write_plots(out: Path, evals: Sequence[ObjectEval], data: dict[str, Any]) -> list[str]:
    """PNG histograms and per-object bars into ``out``; returns their file names."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise MissingDependencyError("matplotlib", "pbss eval's plots (or pass --no-plots)", "viz") from None

    names = [e.name for e in evals]
    files = []

    def save(fig: Any, name: str) -> None:
        FigureCanvasAgg(fig)
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        files.append(name)

    def histogram(values: list[np.ndarray], labels: list[str], name: str, xlabel: str, ylabel: str, *,
                  bins: int, value_range: tuple[float, float] | None = None, title: str | None = None,
                  max_legend: int = 12) -> None:
        """One stacked histogram, a series per object; a legend up to ``max_legend`` series."""
        fig = Figure(figsize=(6, 3.5))
        ax = fig.add_subplot()
        ax.hist(values, bins=bins, range=value_range, stacked=True, label=labels)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        if len(labels) <= max_legend:
            ax.legend(fontsize=7)
        save(fig, name)

    low = 0.8 if all(e.scores.min(initial=1) >= 0.8 for e in evals) else 0.0
    histogram([e.scores for e in evals], names, "scores.png", "grasp score", "grasps", bins=20,
              value_range=(low, 1.0), title="Scores of the kept grasps")
    oc = [e.centring.off_centring_mm[np.isfinite(e.centring.off_centring_mm)] for e in evals]
    histogram(oc, names, "off_centring.png", "off-centring [mm]", "grasps", bins=30,
              title="Off-centring of the kept grasps")

    fig = Figure(figsize=(max(4.0, 0.8 * len(names) + 2), 3.5))
    ax = fig.add_subplot()
    ax.boxplot([v if v.size else np.zeros(1) for v in oc], tick_labels=names)
    ax.set_ylabel("off-centring [mm]")
    ax.tick_params(axis="x", labelrotation=30)
    save(fig, "off_centring_box.png")

    sims = [e.similarity.best for e in evals if e.similarity is not None]
    if sims:
        histogram(sims, [e.name for e in evals if e.similarity is not None], "similarity.png",
                  "similarity of the best match", "reference grasps", bins=20, value_range=(0.0, 1.0),
                  max_legend=len(sims))

    def per_object(section: str, key: str, scale: float = 1.0) -> list[float]:
        objs = data[section]["objects"]
        return [float("nan") if objs.get(n, {}).get(key) is None else scale * objs[n][key] for n in names]

    panels = [("off_centring_mm", "mean", 1.0, "off-centring [mm]"),
              ("time_per_grasp_s", "per_valid_grasp", 1000.0, "ms per valid grasp")]
    if data["robustness"]["objects"]:
        panels.insert(1, ("robustness", "fraction", 100.0, "robust [%]"))
    if data["similarity"]["objects"]:
        panels.insert(0, ("similarity", "mean", 1.0, "similarity"))
    fig = Figure(figsize=(3.2 * len(panels), 3.2))
    for k, (section, key, scale, label) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        ax.bar(range(len(names)), np.nan_to_num(per_object(section, key, scale)))
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
        ax.set_title(label, fontsize=9)
    save(fig, "objects.png")
    return files


def write_report(out: Path, evals: Sequence[ObjectEval], *, similarity: SimilarityConfig | None = None,
                 plots: bool = True) -> dict[str, Any]:
    """Write ``report.json``, ``per_grasp.json``, ``report.md`` and (with ``plots``) PNGs into
    ``out``; returns the numbers."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = report_dict(evals, similarity=similarity)
    atomic_write_bytes(out / "report.json", json.dumps(data, indent=1).encode())
    atomic_write_bytes(out / "per_grasp.json", json.dumps(per_grasp_dict(evals), indent=1).encode())
    for e in evals:
        if e.reference is not None and e.reference.startswith("analytic"):
            gs = GraspSet(object=e.reference.split()[-1], scale=1.0, gripper=e.gripper, generator=f"pbss {__version__} analytic",
                          grasps=list(e.references))
            write_grasps_xml(out / f"references_{e.name}.xml", gs)
    images = write_plots(out, evals, data) if plots and evals else []  # no object, no plot
    atomic_write_bytes(out / "report.md", write_markdown(evals, data, images).encode())
    return data
