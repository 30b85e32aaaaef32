"""A finished run's candidates re-labelled under other physics: valid grasps and robustness, before and after.

Re-simulates every candidate of ``RUN_DIR`` (the same candidates a new run would sample: sampling
does not depend on the physics) under the variant (``bench_contact_variants.py``'s syntax; ``new``
= this version's default impratio and torsional friction on top of the run's physics), confirms the
discovered ones, counts valid grasps (good + confirmed discovered) before and after, and measures
robustness of the new labels the way ``pbss eval`` does: its seeded selection of at most
``--robust-max`` good and as many confirmed discovered grasps, its perturbations and draws.
Prints one JSON line; ``--out FILE`` also keeps each sampled grasp's scores.

    python benchmarks/bench_relabel.py RUN_DIR [--variant new] [--robust-max 50] [--out FILE] [--gripper NAME]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_contact_variants import variant_physics  # noqa: E402

from pbss_engine.config import RunConfig, from_dict  # noqa: E402
from pbss_engine.eval.robustness import robustness  # noqa: E402
from pbss_engine.gripper.registry import load_gripper  # noqa: E402
from pbss_engine.mesh.load import load_mesh  # noqa: E402
from pbss_engine.metric import MetricConfig, Outcome  # noqa: E402
from pbss_engine.orchestration.run_folder import (  # noqa: E402
    CandidateResult,
    confirmation_candidates,
    load_run,
    score_candidates,
)
from pbss_engine.sampling import Candidate  # noqa: E402
from pbss_engine.trials.runner import Trajectory, TrialRunner  # noqa: E402
from pbss_engine.trials.scene import PhysicsConfig, prepare_scene  # noqa: E402


def valid(results: list[CandidateResult], confs: list[Candidate], ctrajs: list[Trajectory], metric: MetricConfig
          ) -> tuple[list[CandidateResult], list[CandidateResult], list[CandidateResult]]:
    """(good, discovered, confirmed discovered) results."""
    cres = {r.candidate_id: r for r in score_candidates(confs, ctrajs, metric)}
    good = [r for r in results if r.outcome is Outcome.GOOD]
    disc = [r for r in results if r.outcome is Outcome.DISCOVERED]
    conf = [r for r in disc if (c := cres.get(r.candidate_id + "d")) is not None and c.outcome is Outcome.GOOD]
    return good, disc, conf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished run folder (pbss run --out)")
    ap.add_argument("--variant", default="new", help="physics variant (default new: this version's contact defaults)")
    ap.add_argument("--robust-max", type=int, default=50, help="good and confirmed discovered grasps each (default 50)")
    ap.add_argument("--workers", type=int, default=2, help="simulation threads (default 2)")
    ap.add_argument("--gripper", default=None,
                    help="re-simulate with this gripper model instead of the run's (the same hand geometry, "
                         "e.g. another pad model; default: the run's)")
    ap.add_argument("--out", type=Path, default=None, help="JSON file for the figures and per-grasp scores (default: none)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    f = args.run
    run = json.loads((f / "run.json").read_text())
    cfg: RunConfig = from_dict(RunConfig, run["config"])
    if args.variant == "new":
        d = PhysicsConfig()
        physics = replace(cfg.physics, impratio=d.impratio, torsional_friction=d.torsional_friction)
    else:
        physics, _ = variant_physics(cfg.physics, args.variant)
    gripper = load_gripper(args.gripper or cfg.gripper)
    obj = load_mesh(run["object"]["path"], scale=float(run["object"]["scale"]), bodies=cfg.bodies)
    lr = load_run(f)
    old = valid(score_candidates(lr.candidates, lr.trajectories, cfg.metric), lr.confirmations,
                lr.confirmation_trajectories, cfg.metric)
    runner = TrialRunner(prepare_scene(obj, gripper, physics=physics, decomposition=cfg.decomposition), cfg.trial,
                         nthread=args.workers)
    res = score_candidates(lr.candidates, runner.run(lr.candidates), cfg.metric)
    confs = confirmation_candidates(res, lr.candidates)
    ctrajs = runner.run(confs)
    ng, nd, nc = valid(res, confs, ctrajs, cfg.metric)
    by_id = {c.id: c for c in lr.candidates}
    conf_by_id = {c.id: c for c in confs}
    good = [by_id[r.candidate_id] for r in ng]
    if args.robust_max and len(good) > args.robust_max:
        good = [good[i] for i in np.sort(np.random.default_rng(0).choice(len(good), args.robust_max, replace=False))]
    found = [conf_by_id[r.candidate_id + "d"] for r in nc]
    if args.robust_max and len(found) > args.robust_max:
        found = [found[i] for i in np.sort(np.random.default_rng(1).choice(len(found), args.robust_max, replace=False))]
    rob = robustness(obj, gripper, good + found, physics=physics, decomposition=cfg.decomposition, trial=cfg.trial,
                     metric=cfg.metric, workers=args.workers)
    w = rob.worst_held
    own = {r.candidate_id: r for r in ng} | {r.candidate_id: r for r in score_candidates(confs, ctrajs, cfg.metric)}
    detail = [{"id": c.id, "kind": "good" if i < len(good) else "disc", "score": own[c.id].scores[own[c.id].worst].score,
               "held": rob.held[:, i].tolist(), "scores": rob.scores[:, i].tolist()} for i, c in enumerate(good + found)]
    out = {"object": f.name, "gripper": gripper.name, "variant": args.variant, "candidates": len(lr.candidates),
           "old": {"good": len(old[0]), "discovered": len(old[1]), "confirmed": len(old[2])},
           "new": {"good": len(ng), "discovered": len(nd), "confirmed": len(nc)},
           "robust": {"n": len(w), "held": int(w.sum()), "n_good": len(good), "held_good": int(w[: len(good)].sum()),
                      "n_disc": len(found), "held_disc": int(w[len(good):].sum()), "per_perturbation": rob.per_perturbation(),
                      "in_hand": rob.in_hand_fraction},
           "seconds": round(time.perf_counter() - t0, 1)}
    print(json.dumps(out), flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(out | {"detail": detail}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
