"""Flags that several ``pbss`` commands share, declared once with their help (units and defaults
read from the config dataclasses, so the help cannot drift from what a run does), and what the
commands make of them: the run config (:func:`run_config`), the metric (:func:`metric_from_args`)
and the progress reporter (:func:`reporter`).

Every flag defaults to ``None`` where a ``--config`` file may set it: the command line overrides
the file, which overrides the dataclass default named in the help.

This module imports no command and no plugin: the plugins (``pbss_viz``, ``pbss_ros``) use it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_cache(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cache", type=Path, default=None, metavar="DIR",
                   help="cache folder for CoACD hulls and scenes (default: $PBSS_CACHE or ~/.cache/pbss)")


def add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (default: progress shown)")


def add_config(p: argparse.ArgumentParser, what: str = "flags override it") -> None:
    p.add_argument("--config", type=Path, default=None, metavar="JSON",
                   help=f"JSON config file ({what}; default: none, the built-in defaults)")


def add_gripper(p: argparse.ArgumentParser) -> None:
    from pbss_engine.config import RunConfig

    p.add_argument("--gripper", default=None,
                   help="gripper name (see `pbss grippers`), MJCF path or menagerie:<robot> "
                        f"(default: {RunConfig.gripper})")


def add_size(p: argparse.ArgumentParser) -> None:
    """--scale, --fit, --material, --density and --mass: how big the object is and what it is made of."""
    from pbss_engine.mesh.load import DEFAULT_MATERIAL, MATERIALS

    p.add_argument("--scale", type=float, default=None, metavar="M_PER_UNIT",
                   help="metres per file unit, e.g. 0.001 for millimetres (default: inferred: a largest "
                        "extent above 2 units is read as mm, otherwise m)")
    p.add_argument("--fit", action="store_true", default=None,
                   help="EGAD-style: scale the object so its largest extent equals the gripper opening "
                        "and its smallest is at most 0.8 x the opening (default: off)")
    presets = ", ".join(f"{name} ({m.density:g} kg/m³, friction {m.friction:g})" for name, m in MATERIALS.items())
    p.add_argument("--material", default=None, metavar="PRESET",
                   help=f"object material: {presets} (default: {DEFAULT_MATERIAL})")
    p.add_argument("--density", type=float, default=None, metavar="KG_M3",
                   help="object density [kg/m³] (default: the material's, 400 for pla_printed)")
    p.add_argument("--mass", type=float, default=None, metavar="KG",
                   help="the object's weighed mass [kg]: COM from the mesh, inertia scaled to it "
                        "(default: density × the mesh's volume)")


def add_bodies(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bodies", choices=["refuse", "largest", "merge"], default=None,
                   help="a mesh of several disconnected bodies: refuse it, keep the largest, "
                        "or keep all as one rigid object (default: refuse)")


def add_sampler(p: argparse.ArgumentParser) -> None:
    """--samples, --orientations, --grasp-mode and --seed."""
    from pbss_engine.config import RunConfig
    from pbss_engine.sampling import SamplerConfig

    d = SamplerConfig()
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help=f"surface points the sampler builds hands at (default: {d.num_samples})")
    p.add_argument("--orientations", type=int, default=None, metavar="N",
                   help=f"hand rotations tried per sample point (default: {d.num_orientations})")
    p.add_argument("--grasp-mode", choices=["outer", "inner", "both"], default=None,
                   help=f"outer: fingers close on the outside; inner: fingers open inside a hole (default: {d.grasp_mode})")
    p.add_argument("--seed", type=int, default=None,
                   help=f"seed of the sampler and of --max-candidates' subset (default: {RunConfig.seed})")


def add_trial(p: argparse.ArgumentParser) -> None:
    """--max-candidates, --gravity and --early-stop."""
    from pbss_engine.trials.runner import GRAVITY_SETS

    p.add_argument("--max-candidates", type=int, default=None, metavar="N",
                   help="validate a seeded random subset of this many candidates (default: 0 = all)")
    sets = ", ".join(f"{k} ({len(v)} trial{'s' if len(v) > 1 else ''} per candidate)" for k, v in GRAVITY_SETS.items())
    p.add_argument("--gravity", default=None, metavar="SET",
                   help=f"gravity directions each candidate is tested under: {sets} (default: down)")
    p.add_argument("--early-stop", dest="early_stop", action=argparse.BooleanOptionalAction, default=None,
                   help="stop each trial once its label is decided under the run's thresholds, about 0.67x the "
                        "physics (default: off, every trial runs the whole 1.0 s protocol, so re-scoring under "
                        "other thresholds, `pbss rescore` and the app's sliders, stays exact)")
    p.add_argument("--prefilter", dest="prefilter", action="store_true", default=None,
                   help="set aside candidates whose pads touch only a point (RMS contact spread below "
                        "prefilter.min_spread, default 1 mm; prefilter.max_pivot > 0 also those whose weight would "
                        "turn them about the closing axis); recorded as predicted failures, not simulated (default: off)")


def add_extra_metrics(p: argparse.ArgumentParser) -> None:
    """--extra-metric: per-trial metrics to compute besides the score (metric.extra)."""
    p.add_argument("--extra-metric", action="append", default=None, metavar="NAME",
                   help="also compute this per-trial metric (repeatable; `pbss metrics` lists them, e.g. hold_slip): "
                        "its fields go into results.json (metrics.NAME), the app's table and the grasp files; "
                        "labels do not change (default: none)")


def add_object_args(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    """The object mesh (positional), --gripper, --scale, --fit, --material and --bodies."""
    from pbss_engine.mesh.load import MESH_SUFFIXES

    kinds = ", ".join(s.lstrip(".").upper() for s in MESH_SUFFIXES)
    p.add_argument("object", nargs=None if required else "?",
                   help=f"object mesh ({kinds})" + ("" if required else "; or 'object' in --config"))
    add_gripper(p)
    add_size(p)
    add_bodies(p)


def mjcf_arg(name: str | None) -> str | None:
    """A gripper flag as given, or its MJCF path made absolute (relative to the working folder)."""
    from pbss_engine.gripper.registry import is_mjcf_path

    return str(Path(name).absolute()) if name and is_mjcf_path(name) else name


def deprecated_where(args: argparse.Namespace) -> list[str]:
    """``pbss run``'s old flags of where trials run, folded into ``--executor`` and ``--workers``
    (``args`` updated); one note a deprecated flag, for the command to show."""
    notes = []
    if getattr(args, "backend", None) is not None:
        notes.append(f"--backend is deprecated: use --executor {args.backend}")
        if getattr(args, "executor", None) is None:
            args.executor = args.backend
    if getattr(args, "mode", None) in ("hst", "hmt"):
        notes.append("--mode hst is deprecated: use --workers 1" if args.mode == "hst"
                     else "--mode hmt is deprecated: it is the default, drop it")
    if getattr(args, "executor", None) == "local":
        args.executor = "threads"
        notes.append("--executor local is deprecated: use --executor threads (the same)")
    return notes


def run_config(args: argparse.Namespace) -> Any:
    """The :class:`~pbss_engine.config.RunConfig` of a command: ``--config`` (or the defaults) with
    the command line's flags applied (absent flags leave the file's values)."""
    from pbss_engine.config import load_config

    obj = getattr(args, "object", None)
    over: dict[str, Any] = {  # paths on the command line are relative to the working folder
        "object": str(Path(obj).absolute()) if obj else None,
        "gripper": mjcf_arg(getattr(args, "gripper", None)),
        "scale": getattr(args, "scale", None),
        "fit_to_gripper": getattr(args, "fit", None),
        "bodies": getattr(args, "bodies", None),
        "physics.material": getattr(args, "material", None),
        "physics.density": getattr(args, "density", None),
        "physics.mass": getattr(args, "mass", None),
        "sampler.num_samples": getattr(args, "samples", None),
        "sampler.num_orientations": getattr(args, "orientations", None),
        "sampler.grasp_mode": getattr(args, "grasp_mode", None),
        "seed": getattr(args, "seed", None),
        "workers": getattr(args, "workers", None),
        "mode": getattr(args, "mode", None),
        "backend": getattr(args, "executor", None) if "backend" in args else None,  # pbss run: where trials run
        "physics_backend": getattr(args, "physics", None),
        "max_candidates": getattr(args, "max_candidates", None),
        "trial.gravity": getattr(args, "gravity", None),
        "metric.extra": getattr(args, "extra_metric", None),
        "early_stop": getattr(args, "early_stop", None),
        "prefilter.enabled": getattr(args, "prefilter", None),
        "out": str(args.out) if getattr(args, "out", None) else None,
    }
    return load_config(getattr(args, "config", None), over)


def metric_from_args(args: argparse.Namespace, base: Any) -> Any:
    """``base`` (a MetricConfig) with the command line's threshold flags applied."""
    from pbss_engine.config import from_dict, to_jsonable
    from pbss_engine.metric import MetricConfig

    d = to_jsonable(base)
    for key, attr in (("pos_th", "pos_th"), ("rot_th", "rot_th"), ("threshold", "threshold"),
                      ("discovered_threshold", "discovered_threshold")):
        v = getattr(args, attr, None)
        if v is not None:
            d[key] = v
    if getattr(args, "w_t", None) is not None:
        d["w_t"], d["w_r"] = args.w_t, 1.0 - args.w_t
    if getattr(args, "extra_metric", None):
        d["extra"] = list(args.extra_metric)
    d["discovered_threshold"] = max(d["discovered_threshold"], d["threshold"])
    return from_dict(MetricConfig, d, "metric")


def reporter(args: argparse.Namespace) -> Any:
    """Progress on stderr for this command (nothing under --quiet)."""
    from pbss_engine.cli.progress import TerminalReporter

    return TerminalReporter(enabled=not getattr(args, "quiet", False))
