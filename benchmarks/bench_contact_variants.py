"""Contact-model variants on a finished run's robustness sample: which setting makes labels hold.

Takes the grasps ``pbss eval`` would re-simulate for robustness (its seeded sample: up to
``--robust-max`` good grasps and as many confirmed discovered ones, from their confirmation pose),
re-simulates each under a variant of the run's physics — nominally (is its label still good or
discovered?) and under every robustness perturbation, with the evaluation's own draws — and prints,
per variant, the share of the sample still kept and the share of the kept ones that hold under every
perturbation (good and discovered apart). Much cheaper than re-running the object: the sample only.

Variants, joined with ``+``: ``base`` (the run's physics), ``ir<X>`` (impratio X), ``tors<X>``
(torsional friction X [m]), ``c6`` (condim 6), ``ns<N>`` (N noslip iterations), ``eq<S>`` (every
equality constraint — the finger coupling, the hold weld — with solref time constant S [s]).

    python benchmarks/bench_contact_variants.py RUN_DIR [--variants base ir30 tors0.008] [--robust-max 50]
                                                [--only pose]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from pbss_engine.config import RunConfig, from_dict
from pbss_engine.eval.evaluate import read_grasps_xml
from pbss_engine.eval.robustness import (
    DEFAULT_PERTURBATIONS,
    Perturbation,
    noisy_candidate,
    perturbed_physics,
    perturbed_trial,
)
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.load import load_mesh
from pbss_engine.orchestration.run_folder import load_run, score_candidates
from pbss_engine.sampling import Candidate
from pbss_engine.trials.runner import TrialRunner
from pbss_engine.trials.scene import PhysicsConfig, prepare_scene


def variant_physics(physics: PhysicsConfig, variant: str) -> tuple[PhysicsConfig, float | None]:
    """(physics, equality solref time constant or None) of a variant such as ``ir30+tors0.008``."""
    eq = None
    for part in variant.split("+"):
        if part == "base":
            continue
        if part.startswith("ir"):
            physics = replace(physics, impratio=float(part[2:]))
        elif part.startswith("tors"):
            physics = replace(physics, torsional_friction=float(part[4:]))
        elif part == "c6":
            physics = replace(physics, condim=6)
        elif part.startswith("ns"):
            physics = replace(physics, noslip_iterations=int(part[2:]))
        elif part.startswith("eq"):
            eq = float(part[2:])
        else:
            raise SystemExit(f"unknown variant part '{part}': use base, ir<X>, tors<X>, c6, ns<N> or eq<S>")
    return physics, eq


def robustness_sample(folder: Path, robust_max: int) -> tuple[list[Candidate], list[str]]:
    """The grasps ``evaluate_run`` re-simulates (its seeds), and their kinds (good / disc)."""
    grasps = read_grasps_xml(folder / "grasps.xml").grasps
    run = load_run(folder)
    by_id = {c.id: c for c in run.candidates}
    good = [by_id[g.id] for g in grasps if g.kind == "good" and g.id in by_id]
    if robust_max and len(good) > robust_max:
        good = [good[i] for i in np.sort(np.random.default_rng(0).choice(len(good), robust_max, replace=False))]
    conf = {c.id: c for c in run.confirmations}
    found = [conf[g.id] for g in grasps if g.kind == "discovered" and g.id in conf]
    if robust_max and len(found) > robust_max:
        found = [found[i] for i in np.sort(np.random.default_rng(1).choice(len(found), robust_max, replace=False))]
    return good + found, ["good"] * len(good) + ["disc"] * len(found)


def share(robust: np.ndarray, among: np.ndarray) -> str:
    return f"{robust[among].mean():.3f}" if among.any() else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished run folder (pbss run --out)")
    ap.add_argument("--variants", nargs="+", default=["base", "ir30"], help="physics variants (default base ir30)")
    ap.add_argument("--robust-max", type=int, default=50,
                    help="good and confirmed discovered grasps each, at most (default 50, as paper_table)")
    ap.add_argument("--only", nargs="*", default=None,
                    help="perturbations to run, by the start of their name (default: every one)")
    ap.add_argument("--workers", type=int, default=2, help="simulation threads (default 2)")
    args = ap.parse_args()
    f = args.run
    run = json.loads((f / "run.json").read_text())
    cfg: RunConfig = from_dict(RunConfig, run["config"])
    gripper = load_gripper(cfg.gripper)
    obj = load_mesh(run["object"]["path"], scale=float(run["object"]["scale"]), bodies=cfg.bodies)
    cands, kinds = robustness_sample(f, args.robust_max)
    kind = np.array(kinds)
    perts = [Perturbation("nominal"), *DEFAULT_PERTURBATIONS]
    print(f"{f.name} ({cfg.gripper}): {int((kind == 'good').sum())} good + {int((kind == 'disc').sum())} confirmed discovered")
    print(f"{'variant':24s} {'kept':>5s} {'robust':>7s} {'good':>6s} {'disc.':>6s}  per perturbation (kept ones)")
    for v in args.variants:
        t0 = time.perf_counter()
        physics, eq = variant_physics(cfg.physics, v)
        held = np.ones((len(perts), len(cands)), bool)
        for k, p in enumerate(perts):
            if args.only is not None and k and not any(p.name.startswith(o) for o in args.only):
                continue
            scene = prepare_scene(obj, gripper, physics=perturbed_physics(physics, p), decomposition=cfg.decomposition)
            if eq is not None:
                scene.model.eq_solref[:, 0] = eq
                scene.model.eq_solimp[:, :3] = (0.99, 0.999, 0.001)
            rng = np.random.default_rng([0, max(k - 1, 0)])  # the evaluation's own draws (eval_robustness)
            pc = [noisy_candidate(c, p, rng) for c in cands]
            trajs = TrialRunner(scene, perturbed_trial(cfg.trial, p), nthread=args.workers).run(pc)
            res = {r.candidate_id: r for r in score_candidates(pc, trajs, cfg.metric)}
            held[k] = [res[c.id].outcome.kept for c in pc]
        nominal, robust = held[0], held[1:].all(axis=0)

        print(f"{v:24s} {nominal.mean():5.2f} {share(robust, nominal):>7s} {share(robust, nominal & (kind == 'good')):>6s} "
              f"{share(robust, nominal & (kind == 'disc')):>6s}  {held[1:][:, nominal].mean(axis=1).round(3).tolist()}"
              f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
