"""``pbss run``: the whole pipeline on one object into a run folder (resumed when started again)."""

from __future__ import annotations

import argparse
from collections.abc import Collection
from pathlib import Path
from types import ModuleType
from typing import Any

from pbss_engine.cli import args as cli_args
from pbss_engine.cli.output import describe_object, print_outputs
from pbss_engine.errors import PbssError


def add_command(sub: Any, plugins: list[ModuleType]) -> None:
    from typing import get_args

    from pbss_engine.config import Backend, PhysicsBackendName, RunConfig, RunMode

    p = sub.add_parser("run", help="sample, validate every candidate in MuJoCo, score, export grasps.xml",
                       description="The whole pipeline on one object: sample candidates, validate each in "
                                   "MuJoCo, score them and write the dataset into a run folder. Started again "
                                   "with the same config it resumes an interrupted run, or says where the "
                                   "finished one is.")
    cli_args.add_object_args(p, required=False)
    cli_args.add_cache(p)
    cli_args.add_config(p)
    cli_args.add_sampler(p)
    p.add_argument("--executor", choices=get_args(Backend), default=None,
                   help="where the trials run: threads (this process, mujoco.rollout's native threads), "
                        "processes (worker processes of one thread each) or ray (Ray workers: a local Ray, "
                        f"or --address; needs the ray extra) (default: {RunConfig.backend})")
    p.add_argument("--address", default=None,
                   help="with --executor ray: the Ray cluster's address, e.g. 10.0.0.1:6379 (default: start a local Ray)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="simulation threads, processes or Ray CPUs (as --executor says); 0 = every core "
                        f"(default: {RunConfig.workers})")
    p.add_argument("--mode", choices=get_args(RunMode), default=None,
                   help="interactive: live in the browser (needs the viz extra); hst and hmt are deprecated "
                        f"(hst: --workers 1, hmt: the default) (default: {RunConfig.mode})")
    p.add_argument("--backend", choices=[b for b in get_args(Backend) if b != "ray"], default=None,
                   help=f"deprecated: the old name of --executor (default: {RunConfig.backend})")
    p.add_argument("--physics", choices=get_args(PhysicsBackendName), default=None,
                   help="physics engine that steps the trials: mujoco (MuJoCo's C engine) or warp (MuJoCo Warp, "
                        "needs pip install 'pbss[warp]'; a CUDA GPU, else slowly the CPU) (default: mujoco)")
    cli_args.add_trial(p)
    cli_args.add_extra_metrics(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="run folder (default: recordings/<object>-<gripper>)")
    p.add_argument("--force", action="store_true",
                   help="overwrite a finished run or a run of another config in --out (default: resume or keep)")
    cli_args.add_quiet(p)
    for plugin in plugins:
        if hasattr(plugin, "add_run_options"):
            plugin.add_run_options(p)


def cmd_run(args: argparse.Namespace, plugins: list[ModuleType], commands: Collection[str] = ()) -> int:
    from pbss_engine.orchestration.executors import executor_for
    from pbss_engine.orchestration.run_folder import FanoutObserver, default_out, finished_run, load_inputs
    from pbss_engine.orchestration.stages import run_pipeline

    notes = cli_args.deprecated_where(args)
    cfg = cli_args.run_config(args)
    if cfg.mode == "interactive":
        for plugin in plugins:
            if hasattr(plugin, "run_interactive"):
                return int(plugin.run_interactive(args, cfg))
        raise PbssError("interactive mode needs the inspector: pip install -e '.[viz]'")
    out = Path(cfg.out or default_out(cfg))
    inputs = load_inputs(cfg)  # bad input fails here, before anything is written
    print(describe_object(inputs[1]), flush=True)
    if not args.force:
        done = finished_run(out, cfg, inputs)
        if done is not None:
            print(f"nothing to do: '{out}' already holds this finished run (same config and files: {done.grasps} "
                  f"grasps of {done.candidates} candidates); pass --force to run it again")
            print_outputs(out, args, plugins, commands)
            return 0
    reporter = cli_args.reporter(args)
    for line in notes:
        reporter.note(line)
    observers = [o for p in plugins if hasattr(p, "make_observer") for o in [p.make_observer(args, cfg, reporter)]
                 if o is not None]
    observer = FanoutObserver(observers) if observers else None
    summary = run_pipeline(cfg, out=out, cache_dir=args.cache, observer=observer, reporter=reporter,
                           force=args.force, inputs=inputs, executor=executor_for(cfg, address=args.address))
    c = summary.counts
    t = summary.timings
    print(
        f"{summary.candidates} candidates, {summary.trials} trials: good {c['good']}, discovered {c['discovered']} "
        f"(confirmed {summary.confirmation.get('confirmed', 0)}), bad {c['bad']}, fall {c['fall']}"
    )
    print(
        f"time: sampling {t['sampling']:.2f} s, scene {t['scene']:.2f} s, simulation {t['simulation']:.2f} s, "
        f"export {t['export']:.2f} s; {t['per_valid_grasp']:.4f} s per valid grasp"
    )
    print(f"{summary.grasps} grasps -> {summary.out / 'grasps.xml'}")
    print_outputs(summary.out, args, plugins, commands)
    return 0
