"""Should a pivot that settles become *discovered* instead of stopping as a fall at 4 cm?

Runs an object (default: the real-size mug, made heavy with ``--mass`` so that rim pinches pivot),
takes every trial that fell while both fingers still touched (reason ``pivoted`` or ``slid``), and
tries those candidates again with no 4 cm stop (``trial.fall_distance`` 1 m): how many settle
(discovered by the metric), and how many of those settled poses hold when confirmed from a fresh
approach. A pivot that settles deserves to be discovered only if its confirmations hold about as
often as other discovered grasps' do.

    python benchmarks/bench_pivot.py [--mass 0.25] [--samples 500] [--object mesh.obj]
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from pbss_engine.config import load_config
from pbss_engine.mesh.demo import real_mug_mesh
from pbss_engine.metric import Outcome
from pbss_engine.orchestration.executors import simulate
from pbss_engine.orchestration.run_folder import (
    confirm,
    confirmation_candidates,
    load_run,
    score_candidates,
)
from pbss_engine.orchestration.stages import run_pipeline
from pbss_engine.trials.scene import load_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", type=Path, default=None, help="mesh (default: the 82 mm real-size mug)")
    ap.add_argument("--mass", type=float, default=0.25,
                    help="object mass [kg] (default 0.25: the mug's old hull mass; 0 = density x volume)")
    ap.add_argument("--fit", action="store_true", help="fit the object to the opening, EGAD-style (default: off)")
    ap.add_argument("--samples", type=int, default=500, help="sampler samples (default 500)")
    ap.add_argument("--gripper", default="franka_hand", help="gripper (default franka_hand)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="pbss_pivot_"))
    obj = args.object
    if obj is None:
        obj = work / "mug82.obj"
        real_mug_mesh().export(obj)
    cfg = load_config(None, {"object": str(obj), "gripper": args.gripper, "physics.mass": args.mass or None,
                             "sampler.num_samples": args.samples, "fit_to_gripper": args.fit})
    run_pipeline(cfg, out=work / "run")
    run = load_run(work / "run")
    results = score_candidates(run.candidates, run.trajectories, cfg.metric)
    held_falls = [r for r in results if r.outcome is Outcome.FALL and r.reason in ("pivoted", "slid")]
    print(f"{len(results)} candidates: " + ", ".join(f"{k} {v}" for k, v in
          sorted(collections.Counter(f"{r.outcome.value}/{r.reason or '-'}" for r in results).items())))
    conf = confirm(results, run.candidates, run.confirmations, run.confirmation_trajectories, cfg.metric)
    n_disc = len(conf)
    n_ok = sum(c.confirmed for c in conf.values())
    print(f"discovered in the run: {n_disc}, confirmed {n_ok}" + (f" ({100 * n_ok / n_disc:.0f} %)" if n_disc else ""))
    if not held_falls:
        print("no fall with both fingers touching: nothing to decide on this object")
        return 0
    ids = {r.candidate_id for r in held_falls}
    cands = [c for c in run.candidates if c.id in ids]
    long_trial = replace(cfg.trial, fall_distance=1.0)
    scene = load_scene(run.scene_xml)
    trajs = simulate(scene.xml_path, cands, long_trial, workers=2)
    again = score_candidates(cands, trajs, cfg.metric)
    print(f"{len(held_falls)} falls with both fingers touching ({collections.Counter(r.reason for r in held_falls)}), "
          "without the 4 cm stop: " + ", ".join(f"{k} {v}" for k, v in
          sorted(collections.Counter(f"{r.outcome.value}/{r.reason or '-'}" for r in again).items())))
    settled = [r for r in again if r.outcome is Outcome.DISCOVERED]
    if settled:
        ctrajs = simulate(scene.xml_path, confirmation_candidates(settled, cands), cfg.trial, workers=2)
        c2 = confirm(settled, cands, confirmation_candidates(settled, cands), ctrajs, cfg.metric)
        ok = sum(c.confirmed for c in c2.values())
        print(f"settled pivots confirmed: {ok} of {len(settled)} ({100 * ok / len(settled):.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
