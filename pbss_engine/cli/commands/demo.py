"""``pbss demo``: the whole pipeline on a generated mug, nothing to download."""

from __future__ import annotations

import argparse
from collections.abc import Collection
from pathlib import Path
from typing import Any

from pbss_engine.cli import args as cli_args
from pbss_engine.cli.output import print_outputs


def add_command(sub: Any) -> None:
    p = sub.add_parser("demo", help="the whole pipeline on a generated object, in a minute or two",
                       description="Generate a mug, run the whole pipeline on it and print where the "
                                   "dataset is: a first look at PBSS with nothing to download.")
    cli_args.add_cache(p)
    p.add_argument("--out", type=Path, default=Path("recordings/demo"), metavar="DIR",
                   help="folder for the mug and its run (default: recordings/demo)")
    p.add_argument("--gripper", default="franka_hand",
                   help="gripper name, MJCF path or menagerie:<robot> (default: franka_hand)")
    cli_args.add_quiet(p)


def cmd_demo(args: argparse.Namespace, commands: Collection[str] = ()) -> int:
    from pbss_engine.config import load_config
    from pbss_engine.mesh.demo import demo_object
    from pbss_engine.orchestration.stages import run_pipeline

    path = demo_object(args.out)
    cfg = load_config(None, {"object": str(path), "gripper": args.gripper, "max_candidates": 400})
    summary = run_pipeline(cfg, out=args.out / "run", cache_dir=args.cache, reporter=cli_args.reporter(args),
                           force=True)
    c = summary.counts
    print(f"demo object {path}: {summary.trials} trials, good {c['good']}, discovered {c['discovered']}, "
          f"bad {c['bad']}, fall {c['fall']} in {summary.timings['total']:.1f} s")
    print_outputs(summary.out, args, [], commands)
    return 0
