"""``pbss batch``: many objects into one dataset, on every core or a Ray cluster (the library:
:mod:`pbss_engine.orchestration.batch`)."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from pbss_engine.cli import args as cli_args


def add_command(sub: Any) -> None:
    from typing import get_args

    from pbss_engine.config import ExecutorName, RunConfig

    p = sub.add_parser("batch", help="many objects into one dataset, on every core or a Ray cluster",
                       description="Every object through the whole pipeline into one dataset folder: one run "
                                   "folder per object, dataset.json and a flat grasp table. Started again with "
                                   "the same config it resumes, skipping finished objects.")
    p.add_argument("objects", nargs="*", help="mesh files (OBJ, STL, PLY, OFF, GLB) or folders of them")
    p.add_argument("--list", type=Path, default=None, metavar="FILE",
                   help="text file with one mesh path per line, relative to its folder (default: none)")
    cli_args.add_gripper(p)
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="dataset folder: one folder per object + dataset.json (required)")
    p.add_argument("--executor", choices=[*get_args(ExecutorName), "local"], default="threads",
                   help="where the work runs: threads (this machine: trials on native threads beside processes "
                        "preparing objects), processes (trials in worker processes of one thread each), ray (a "
                        "Ray cluster, needs the ray extra); local: deprecated name of threads (default: threads)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address, e.g. 10.0.0.1:6379 (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="cores to use (local) or Ray CPUs to start; 0 = all (default: 0)")
    p.add_argument("--prepare-workers", type=int, default=0, metavar="N",
                   help="local: processes preparing objects (sampling, CoACD) (default: 0 = one per core)")
    cli_args.add_config(p)
    cli_args.add_size(p)
    cli_args.add_sampler(p)
    cli_args.add_trial(p)
    cli_args.add_extra_metrics(p)
    p.add_argument("--chunk", type=int, default=None, metavar="N",
                   help=f"candidates per work unit and resumable part (default: {RunConfig.chunk_size})")
    p.add_argument("--table", choices=["csv", "parquet"], default="csv",
                   help="format of the flat grasp table; parquet needs the parquet extra (default: csv)")
    cli_args.add_cache(p)
    p.add_argument("--force", action="store_true",
                   help="redo objects already finished, and runs of another config (default: keep them)")
    cli_args.add_quiet(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON (default: text)")
    p.set_defaults(handler=cmd_batch)


def cmd_batch(args: argparse.Namespace) -> int:
    from pbss_engine.orchestration.batch import (
        INDEX,
        ObjectState,
        check_folders,
        collect_objects,
        run_batch,
        unit_decisions,
    )
    from pbss_engine.orchestration.executors import make_executor

    notes = cli_args.deprecated_where(args)
    base = cli_args.run_config(args)
    if args.chunk is not None:
        base = replace(base, chunk_size=args.chunk)
    items = collect_objects(args.objects, list_file=args.list)
    if args.table == "parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            from pbss_engine.errors import MissingDependencyError

            raise MissingDependencyError("pyarrow", "--table parquet", "parquet") from None
    todo = check_folders(base, items, args.out, force=args.force)
    if not todo and (args.out / INDEX).is_file() and (args.out / f"grasps.{args.table}").is_file():
        index = json.loads((args.out / INDEX).read_text())
        totals = index.get("totals", {})
        print(f"nothing to do: every one of the {len(items)} objects is already finished in '{args.out}' with this "
              f"config ({totals.get('grasps', '?')} grasps); pass --force to redo them")
        print(f"dataset  {args.out / INDEX}, {args.out / ('grasps.' + args.table)}")
        return 0
    executor = make_executor(args.executor, address=args.address, workers=args.workers,
                             prepare_workers=args.prepare_workers)
    reporter = cli_args.reporter(args)
    for line in notes:
        reporter.note(line)
    summary = run_batch(base, items, out=args.out, executor=executor, cache_dir=args.cache, force=args.force,
                        table_format=args.table, reporter=reporter)
    done = [o for o in summary.objects if o.status is ObjectState.DONE]
    if args.json:
        print(json.dumps({"objects": [o.to_json() for o in summary.objects], "trials": summary.trials,
                          "seconds": summary.seconds, "executor": summary.executor}))
    else:
        grasps = sum(o.grasps for o in summary.objects)
        line = (f"{len(done)}/{len(summary.objects)} objects done, {grasps} grasps, {summary.trials} trials simulated "
                f"in {summary.seconds:.1f} s ({summary.executor}) -> {summary.out / INDEX}")
        print(line)
        units = unit_decisions(summary.out, [o.name for o in summary.objects if o.status is ObjectState.DONE])
        if units:
            print("units: " + "; ".join(units))
        for o in summary.failures:
            print(f"failed: {o.name}: {o.error}")
    return 1 if summary.failures else 0
