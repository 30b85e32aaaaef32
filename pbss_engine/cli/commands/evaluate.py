"""``pbss eval``: the paper's evaluation of finished runs (the library: :mod:`pbss_engine.eval.evaluate`,
the report: :mod:`pbss_engine.eval.report`)."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from pbss_engine.cli import args as cli_args
from pbss_engine.errors import InputError


def add_command(sub: Any) -> None:
    p = sub.add_parser(
        "eval",
        help="similarity, centring, robustness and time per grasp of one or more runs",
        description="Evaluate finished runs (one object each) as the paper does; writes report.md, report.json and plots.",
    )
    p.add_argument("run_dir", nargs="+", type=Path, help="run folder(s) of `pbss run`")
    p.add_argument("--out", type=Path, default=None, help="report folder (default: the first RUN_DIR/eval)")
    p.add_argument("--reference", dest="references", action="append", default=None, metavar="XML|SHAPE",
                   help="reference grasps: a grasps XML, or an analytic shape; once per run, in order (default: none, no similarity)")
    p.add_argument("--analytic", dest="references", action="append", metavar="SHAPE",
                   help="analytic references box:WxDxH, cylinder:RxH or ring:RinxRoutxH [m], the run's mesh frame (default: none)")
    p.add_argument("--max-dist", type=float, default=0.08, help="similarity: distance [m] that scores 0 (default: 0.08)")
    p.add_argument("--w-t", type=float, default=0.7, help="similarity: translation weight, 0..1; rotation weight = 1 - w_t (default: 0.7)")
    p.add_argument("--rd", choices=["angle", "dot"], default="angle", help="similarity: rotation distance, angle/pi or 1-|q.q'| (default: angle)")
    p.add_argument("--robust-max", type=int, default=100, help="good grasps, and as many confirmed discovered ones, re-simulated per object (seeded samples); 0 = all (default: 100)")
    p.add_argument("--no-robustness", action="store_true", help="skip the perturbed re-runs (default: run them)")
    p.add_argument("--workers", type=int, default=0, help="threads for the re-runs; 0 = as many as the run used (default: 0)")
    p.add_argument("--cache", type=Path, default=None, metavar="DIR",
                   help="cache folder for CoACD hulls and scenes (default: $PBSS_CACHE or ~/.cache/pbss)")
    p.add_argument("--seed", type=int, default=0, help="seed of the robustness sample and pose noise (default: 0)")
    p.add_argument("--no-plots", action="store_true", help="no PNGs, so no matplotlib needed (default: plots)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (default: progress shown)")
    p.set_defaults(handler=cmd_eval)


def _check_eval_args(args: argparse.Namespace) -> list[str | None]:
    refs = args.references or []
    if refs and len(refs) != len(args.run_dir):
        raise InputError(
            f"{len(refs)} reference(s) for {len(args.run_dir)} run(s): give one --reference/--analytic per run, "
            "in the order of the runs, or none"
        )
    if args.robust_max < 0:
        raise InputError(f"--robust-max must be ≥ 0 (0 = all), got {args.robust_max}")
    if args.workers < 0:
        raise InputError(f"--workers must be ≥ 0, got {args.workers}")
    if not 0.0 <= args.w_t <= 1.0:
        raise InputError(f"--w-t must lie in [0, 1], got {args.w_t}")
    return list(refs) if refs else [None] * len(args.run_dir)


def cmd_eval(args: argparse.Namespace) -> int:
    from pbss_engine.eval.evaluate import ObjectEval, evaluate_run, summary_lines
    from pbss_engine.eval.report import write_report
    from pbss_engine.eval.similarity import SimilarityConfig
    from pbss_engine.progress import task

    refs = _check_eval_args(args)
    sim = SimilarityConfig(max_dist=args.max_dist, w_t=args.w_t, w_r=1.0 - args.w_t, rotation_distance=args.rd)
    out = args.out or Path(args.run_dir[0]) / "eval"
    evals: list[ObjectEval] = []
    reporter = cli_args.reporter(args)
    for folder, ref in zip(args.run_dir, refs, strict=True):
        e = evaluate_run(folder, reference=ref, similarity=sim, robust=not args.no_robustness,
                         robust_max=args.robust_max, workers=args.workers, cache_dir=args.cache, seed=args.seed,
                         reporter=reporter)
        if any(o.name == e.name for o in evals):
            e = replace(e, name=f"{e.name}@{Path(folder).name}")
        evals.append(e)
    with task(reporter, f"writing the report to {out}"):
        data = write_report(out, evals, similarity=sim, plots=not args.no_plots)
    for line in summary_lines(data):
        print(line)
    print(f"report: {out / 'report.md'}, {out / 'report.json'}")
    return 0
