"""``pbss sample``: GPD-style grasp candidates from the CAD, no simulation."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from pbss_engine.cli import args as cli_args
from pbss_engine.cli.output import describe_object


def add_command(sub: Any) -> None:
    p = sub.add_parser("sample", help="GPD-style grasp candidates from the CAD",
                       description="Sample GPD-style grasp candidates on an object (no simulation).")
    cli_args.add_object_args(p)
    cli_args.add_sampler(p)
    cli_args.add_config(p, "its sampler section; flags override it")
    p.add_argument("--out", type=Path, default=Path("candidates.json"),
                   help="candidates file to write (default: candidates.json)")
    cli_args.add_quiet(p)


def cmd_sample(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from pbss_engine.gripper.registry import load_gripper
    from pbss_engine.io.candidates import save_candidates
    from pbss_engine.orchestration.run_folder import prepare_object, sampled_candidates

    cfg = cli_args.run_config(args)
    gripper = load_gripper(cfg.gripper)
    obj = prepare_object(cfg, gripper)
    print(describe_object(obj), flush=True)
    # every candidate, with the run's seed; refuses an object the sampler finds nothing to grasp on
    cands, seconds = sampled_candidates(replace(cfg, max_candidates=0), obj, gripper, reporter=cli_args.reporter(args))
    save_candidates(args.out, cands, object_path=obj.path, gripper_name=gripper.name, scale=obj.scale)
    n_out = sum(c.mode == "outer" for c in cands)
    print(f"{len(cands)} candidates ({n_out} outer, {len(cands) - n_out} inner) in {seconds:.2f} s -> {args.out}")
    return 0
