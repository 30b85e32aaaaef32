"""Do labels agree better with survival under perturbation with a tug after the lift? Which good
grasps are fragile?

For a few EGAD objects (fitted): sample candidates, simulate them with the default protocol and
with a shake after the hold (``trial.shake_steps``: the hand dips and rises ``--amplitude`` at
``--hz``), and under each robustness perturbation with the default protocol. A candidate
*survives* when under every perturbation it neither falls nor ends more than 5 mm / 5° from its
release pose (the physical criterion of ``calibrate_thresholds.py``). For each protocol: how many
good labels, their precision (good that survive), recall (survivors labelled good) and F1; and
for the default protocol, the survival of good grasps by contacts per pad at the end (one contact
point per pad: an edge or a rim).

    python benchmarks/bench_shake.py [--objects G2 C4] [--per-object 150] [--amplitude 0.01] [--hz 4]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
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
from pbss_engine.metric import Outcome, score_poses
from pbss_engine.orchestration.run_folder import prepare_object
from pbss_engine.sampling import sample_candidates
from pbss_engine.trials.runner import TrialRunner
from pbss_engine.trials.scene import prepare_scene

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"


def stats(good: np.ndarray, survive: np.ndarray) -> tuple[int, float, float, float, float]:
    tp = float((good & survive).sum())
    prec = tp / good.sum() if good.sum() else float("nan")
    rec = tp / survive.sum() if survive.sum() else float("nan")
    f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return int(good.sum()), prec, rec, f1, float((good == survive).mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", nargs="+", default=["G2", "C4"], help="EGAD objects (default G2 C4)")
    ap.add_argument("--gripper", default="franka_hand", help="gripper (default franka_hand)")
    ap.add_argument("--per-object", type=int, default=150, help="candidates per object (default 150)")
    ap.add_argument("--amplitude", type=float, default=0.01, help="shake amplitude [m] (default 0.01)")
    ap.add_argument("--hz", type=float, default=4.0, help="shake frequency [Hz] (default 4)")
    ap.add_argument("--shake-steps", type=int, default=200, help="shake duration [steps] (default 200 = 0.4 s)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="threads (default: every core)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    labels: dict[str, list[bool]] = {"default": [], "shake": []}
    survive: list[bool] = []
    pads: list[int] = []
    for name in args.objects:
        cfg = load_config(None, {"object": str(DATA / f"{name}.obj"), "gripper": args.gripper, "fit_to_gripper": True})
        gripper = load_gripper(cfg.gripper)
        obj = prepare_object(cfg, gripper)
        cands = sample_candidates(obj.mesh, gripper.geometry, cfg.sampler, rng=np.random.default_rng(0))
        pick = np.random.default_rng(1).choice(len(cands), min(args.per_object, len(cands)), replace=False)
        cands = [cands[i] for i in sorted(pick)]
        scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition)
        shaken = replace(cfg.trial, shake_steps=args.shake_steps, shake_amplitude=args.amplitude, shake_hz=args.hz)
        for label, trial in (("default", cfg.trial), ("shake", shaken)):
            trajs = TrialRunner(scene, trial, nthread=args.workers).run(cands)
            labels[label] += [score_poses(t.poses, t.fell, cfg.metric).outcome is Outcome.GOOD for t in trajs]
            if label == "default":
                pads += [int(min(t.contacts[-1, 0], t.contacts[-1, 1])) if len(t.contacts) else 0 for t in trajs]
        ok = np.ones(len(cands), bool)
        for k, p in enumerate(DEFAULT_PERTURBATIONS):
            pscene = prepare_scene(obj, gripper, physics=perturbed_physics(cfg.physics, p), decomposition=cfg.decomposition)
            rng = np.random.default_rng([0, k])
            pt = TrialRunner(pscene, perturbed_trial(cfg.trial, p), nthread=args.workers).run(
                [noisy_candidate(c, p, rng) for c in cands])
            ok &= np.array([in_hand(t) for t in pt])
        survive += ok.tolist()
        print(f"{name}: {len(cands)} candidates, {int(ok.sum())} survive every perturbation", flush=True)
    s = np.array(survive)
    print(f"\n{len(s)} candidates, {int(s.sum())} survive; {time.perf_counter() - t0:.0f} s; shake {args.amplitude * 1000:g} mm "
          f"at {args.hz:g} Hz for {args.shake_steps} steps")
    print(f"{'protocol':10s} {'good':>5s} {'precision':>9s} {'recall':>7s} {'F1':>6s} {'agree':>6s}")
    for label, g in labels.items():
        n, prec, rec, f1, agree = stats(np.array(g), s)
        print(f"{label:10s} {n:5d} {prec:9.3f} {rec:7.3f} {f1:6.3f} {agree:6.3f}")
    good = np.array(labels["default"])
    pc = np.array(pads)
    print("\ngood grasps (default protocol) by contacts per pad at the end (the fewer of the two fingers):")
    for lo, hi, text in ((0, 1, "1 contact"), (2, 3, "2-3 contacts"), (4, 10**6, ">= 4 contacts")):
        sel = good & (pc >= lo) & (pc <= hi)
        if sel.any():
            print(f"  {text:14s} {int(sel.sum()):5d} good, {s[sel].mean():.3f} survive")
    return 0


if __name__ == "__main__":
    sys.exit(main())
