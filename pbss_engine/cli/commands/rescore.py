"""``pbss rescore``: re-label a saved run under new thresholds, from its trajectories."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pbss_engine.cli.args import metric_from_args


def add_command(sub: Any) -> None:
    from pbss_engine.metric import MetricConfig

    m = MetricConfig()
    p = sub.add_parser("rescore", help="re-label a saved run under new thresholds (no simulation)",
                       description="Score a finished run again from its saved trajectories under other "
                                   "thresholds; writes RUN_DIR/rescored/ (results.json, grasps.xml).")
    p.add_argument("run_dir", type=Path, help="run folder of `pbss run`")
    p.add_argument("--pos-th", type=float, default=None, metavar="M",
                   help=f"mean movement per record interval [m] that scores St = 0 (default: the run's, {m.pos_th:g})")
    p.add_argument("--rot-th", type=float, default=None,
                   help=f"mean 1 - (q.q')^2 per record interval that scores Sr = 0 (default: the run's, {m.rot_th:g})")
    p.add_argument("--threshold", type=float, default=None,
                   help=f"score at or above which a grasp is good, 0..1 (default: the run's, {m.threshold:g})")
    p.add_argument("--discovered-threshold", type=float, default=None,
                   help="second-half score at or above which a failed grasp counts as discovered, 0..1 "
                        f"(default: the run's, {m.discovered_threshold:g})")
    p.add_argument("--w-t", type=float, default=None,
                   help=f"translation weight, 0..1; rotation weight = 1 - w_t (default: the run's, {m.w_t:g})")
    p.add_argument("--extra-metric", action="append", default=None, metavar="NAME",
                   help="compute this per-trial metric into rescored/results.json (repeatable; `pbss metrics` lists "
                        "them) (default: the run's metric.extra)")
    p.add_argument("--confirm", action="store_true",
                   help="simulate the confirmation trials of discovered poses the new thresholds need and the run "
                        "lacks (default: off, rescoring never simulates; without them such poses are not written)")
    p.add_argument("--finish", action="store_true",
                   help="for a run made with --early-stop: simulate to the end the trials it stopped that these "
                        "thresholds do not decide, and save them in the run, so every label is exact (default: "
                        "off, rescoring never simulates; such labels come from what the trials recorded)")
    p.add_argument("--json", action="store_true", help="print one JSON object (default: text)")


def cmd_rescore(args: argparse.Namespace) -> int:
    from pbss_engine.io.results import count_outcomes
    from pbss_engine.orchestration.run_folder import (
        load_run,
        rescore_confirmations,
        rescore_run,
        undecided_trials,
    )

    run = load_run(args.run_dir)
    metric = metric_from_args(args, run.config.metric)
    open_trials = len(undecided_trials(run, metric))
    finished, undecided = (open_trials, 0) if args.finish else (0, open_trials)  # finished ones are whole trials now
    results, changes, seconds = rescore_run(run, metric, simulate_missing=args.confirm, finish=args.finish)
    counts = count_outcomes(results)
    # the run as loaded, unless --confirm or --finish has just added trials to its files
    conf = rescore_confirmations(args.run_dir if args.confirm or args.finish else run, metric)
    if args.json:
        print(json.dumps({"counts": counts, "changes": changes, "seconds": seconds, "trials": len(run.trajectories),
                          "confirmation": conf, "undecided": undecided, "finished": finished}))
        return 0
    print(f"re-scored {len(results)} candidates ({len(run.trajectories)} trials) in {seconds * 1000:.1f} ms")
    print("counts: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print("changes: " + (", ".join(f"{k} {v}" for k, v in sorted(changes.items())) or "none"))
    print(f"discovered {conf['discovered']}: confirmed {conf['confirmed']}, unconfirmed {conf['unconfirmed']}")
    if conf["missing"]:
        print(f"{conf['missing']} discovered poses under these thresholds were never tried again, so they are not "
              "written as grasps: add --confirm to simulate their confirmation trials")
    if finished:
        print(f"finished {finished} candidates' trials that this run stopped early and these thresholds do not "
              "decide (saved in its trajectories.npz)")
    if undecided:
        print(f"{undecided} candidates have trials this run stopped once decided under its own thresholds "
              "(early_stop) that these thresholds do not decide: their labels are approximate; add --finish to "
              "simulate those trials to the end")
    print(f"-> {Path(args.run_dir) / 'rescored'}")
    return 0
