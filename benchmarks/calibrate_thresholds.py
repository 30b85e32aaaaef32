"""Choose the metric's default thresholds by measurement.

For a few EGAD objects: simulate candidates once (nominal physics), then re-simulate each under
the robustness perturbations (friction −30 %, mass +50 %, pose noise 2 mm / 2°, timestep / 2).
A candidate *survives* when, under every perturbation, the object neither falls nor ends more than
``--hold-mm`` / ``--hold-deg`` away from where it was released: a physical criterion that does not
depend on the thresholds being chosen. Then sweep (pos_th, rot_th, threshold) on the nominal
trajectories and print, for each setting, how well "good" predicts survival (precision, recall,
F1). The default is the setting with the best F1 among those with precision ≥ 0.95.

    python benchmarks/calibrate_thresholds.py [--objects A0 B2 G2] [--per-object 200]
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time
from pathlib import Path

import numpy as np

from pbss_engine.config import load_config
from pbss_engine.eval.robustness import (
    DEFAULT_PERTURBATIONS,
    in_hand,
    noisy_candidate,
    perturbed_physics,
    perturbed_trial,
)
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.metric import MetricConfig, Outcome, score_poses
from pbss_engine.orchestration.run_folder import prepare_object
from pbss_engine.sampling import sample_candidates
from pbss_engine.trials.runner import Trajectory, TrialRunner
from pbss_engine.trials.scene import prepare_scene

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--objects", nargs="+", default=["A0", "B2", "G2"])
    ap.add_argument("--gripper", default="franka_hand")
    ap.add_argument("--per-object", type=int, default=200)
    ap.add_argument("--hold-mm", type=float, default=5.0)
    ap.add_argument("--hold-deg", type=float, default=5.0)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    t_start = time.perf_counter()
    nominal: list[Trajectory] = []
    survive: list[bool] = []
    for name in args.objects:
        mesh = DATA / f"{name}.obj"
        if not mesh.exists():
            print(f"{mesh} not found: this benchmark needs ../shared/data/egad_eval", file=sys.stderr)
            return 2
        # whole trials: a sweep of thresholds must not see trials cut under the default ones (early_stop)
        cfg = load_config(None, {"object": str(mesh), "gripper": args.gripper, "fit_to_gripper": True,
                                 "early_stop": False})
        gripper = load_gripper(cfg.gripper)
        obj = prepare_object(cfg, gripper)
        cands = sample_candidates(obj.mesh, gripper.geometry, cfg.sampler, rng=np.random.default_rng(0))
        pick = np.random.default_rng(1).choice(len(cands), min(args.per_object, len(cands)), replace=False)
        cands = [cands[i] for i in sorted(pick)]
        scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition)
        trajs = TrialRunner(scene, cfg.trial, nthread=args.workers).run(cands)
        ok = np.ones(len(cands), bool)
        for k, p in enumerate(DEFAULT_PERTURBATIONS):
            pscene = prepare_scene(obj, gripper, physics=perturbed_physics(cfg.physics, p), decomposition=cfg.decomposition)
            rng = np.random.default_rng([0, k])
            pc = [noisy_candidate(c, p, rng) for c in cands]
            pt = TrialRunner(pscene, perturbed_trial(cfg.trial, p), nthread=args.workers).run(pc)
            ok &= np.array([in_hand(t, hold_m=args.hold_mm / 1000, hold_rad=np.deg2rad(args.hold_deg)) for t in pt])
        nominal.extend(trajs)
        survive.extend(ok.tolist())
        print(f"{name}: {len(cands)} candidates, {ok.sum()} survive every perturbation ({ok.mean():.0%})")
    s = np.array(survive)
    print(f"\n{len(s)} candidates, {s.sum()} survivors ({s.mean():.1%}); simulated in {time.perf_counter() - t_start:.0f} s\n")

    rows = []
    for pos_th, rot_th, thr in itertools.product(
        [0.00025, 0.0005, 0.001, 0.002, 0.004], [0.0001, 0.00025, 0.0005, 0.001, 0.002], [0.5, 0.6, 0.7, 0.8, 0.9]
    ):
        m = MetricConfig(pos_th=pos_th, rot_th=rot_th, threshold=thr, discovered_threshold=max(thr, 0.9))
        good = np.array([score_poses(t.poses, t.fell, m).outcome is Outcome.GOOD for t in nominal])
        tp = float((good & s).sum())
        prec = tp / good.sum() if good.sum() else float("nan")
        rec = tp / s.sum() if s.sum() else float("nan")
        f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
        rows.append((pos_th, rot_th, thr, int(good.sum()), prec, rec, f1))
    ok_rows = [r for r in rows if r[4] >= 0.95] or rows
    best = max(ok_rows, key=lambda r: (r[6], r[4]))
    print(f"{'pos_th mm':>9s} {'rot_th':>8s} {'thresh':>6s} {'good':>5s} {'prec':>6s} {'recall':>6s} {'F1':>6s}")
    for r in sorted(rows, key=lambda r: -r[6])[:15]:
        mark = "  <- chosen" if r == best else ""
        print(f"{r[0] * 1000:9.2f} {r[1]:8.5f} {r[2]:6.2f} {r[3]:5d} {r[4]:6.3f} {r[5]:6.3f} {r[6]:6.3f}{mark}")
    d = MetricConfig()
    cur = next(r for r in rows if (r[0], r[1], r[2]) == (d.pos_th, d.rot_th, d.threshold)) if any(
        (r[0], r[1], r[2]) == (d.pos_th, d.rot_th, d.threshold) for r in rows) else None
    print(f"\nbest (precision >= 0.95): pos_th {best[0] * 1000:.2f} mm, rot_th {best[1]}, threshold {best[2]} "
          f"-> precision {best[4]:.3f}, recall {best[5]:.3f}")
    if cur:
        print(f"current defaults: pos_th {d.pos_th * 1000:.2f} mm, rot_th {d.rot_th}, threshold {d.threshold} "
              f"-> precision {cur[4]:.3f}, recall {cur[5]:.3f}, F1 {cur[6]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
