"""Would a neighbourhood test make good labels robust? For a finished run: take up to ``--max``
good grasps (seeded), measure their robustness (every perturbation of ``pbss eval``), then try each
once more at a seeded 2 mm / 2° pose offset (other draws than robustness's) and report how many
pass and how robust those that pass are.

    python benchmarks/bench_neighbourhood.py RUN_DIR [--max 100] [--seeds 101 202] [--discovered]

``--discovered`` takes up to ``--max`` confirmed discovered grasps (their confirmation poses) instead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pbss_engine.eval.robustness import DEFAULT_PERTURBATIONS, noisy_candidate, robustness
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.metric import Outcome
from pbss_engine.orchestration.run_folder import load_run, prepare_object, score_candidates
from pbss_engine.trials.runner import TrialRunner
from pbss_engine.trials.scene import prepare_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path, help="a finished pbss run folder")
    ap.add_argument("--max", type=int, default=100, help="good grasps tried (default 100)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 202], help="offset draws (default 101 202)")
    ap.add_argument("--workers", type=int, default=2, help="threads (default 2)")
    ap.add_argument("--discovered", action="store_true",
                    help="confirmed discovered grasps (from their confirmation pose) instead of good ones")
    args = ap.parse_args()
    run = load_run(args.run_dir)
    cfg = run.config
    by_id = {c.id: c for c in run.candidates}
    if args.discovered:
        by_id = {c.id: c for c in run.confirmations}
        good = [by_id[r.candidate_id] for r in score_candidates(run.confirmations, run.confirmation_trajectories,
                                                                cfg.metric) if r.outcome is Outcome.GOOD]
    else:
        good = [by_id[r.candidate_id] for r in score_candidates(run.candidates, run.trajectories, cfg.metric)
                if r.outcome is Outcome.GOOD]
    pick = np.sort(np.random.default_rng(0).choice(len(good), min(args.max, len(good)), replace=False))
    good = [good[i] for i in pick]
    gripper = load_gripper(cfg.gripper)
    obj = prepare_object(cfg, gripper)
    held = robustness(obj, gripper, good, physics=cfg.physics, decomposition=cfg.decomposition, trial=cfg.trial,
                      metric=cfg.metric, workers=args.workers).worst_held
    scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition)
    pose = next(p for p in DEFAULT_PERTURBATIONS if p.pose_noise_m)
    for seed in args.seeds:
        rng = np.random.default_rng([seed])
        moved = [noisy_candidate(c, pose, rng) for c in good]
        res = {r.candidate_id: r for r in score_candidates(moved, TrialRunner(scene, cfg.trial, nthread=args.workers)
                                                           .run(moved), cfg.metric)}
        ok = np.array([res[c.id].outcome.kept for c in good])
        failed = f"{held[~ok].mean():.3f}" if (~ok).any() else "-"
        print(f"seed {seed}: {len(good)} {'confirmed discovered' if args.discovered else 'good'}, {held.mean():.3f} robust; {int(ok.sum())} pass the neighbourhood test "
              f"({ok.mean():.3f}), {held[ok].mean():.3f} of them robust, {failed} of those that fail")
    return 0


if __name__ == "__main__":
    sys.exit(main())
