"""Convex decomposition settings: CoACD seconds per object vs label agreement vs hull count, in one run.

    python benchmarks/bench_coacd.py [--objects A0 B2 D1 E3 G2] [--configs today seed1 vh32 ...]
                                     [--candidates 150] [--robust-grasps 25] [--jobs 2] [--cache DIR]
                                     [--reference chv256]

For every EGAD object (fitted to franka_hand) and every decomposition setting below, CoACD runs
once in a worker process (one thread; its CPU seconds and wall seconds are recorded). The same
seeded subset of the object's candidates is then simulated in the scene of each setting, and each
setting's outcome labels are compared with those of ``today`` (the current default; the baseline
column). Robustness: the first --robust-grasps grasps labelled good under each setting are re-run
under the four perturbations of ``pbss eval`` (friction -30 %, mass +50 %, 2 mm / 2 deg pose noise,
half timestep) and the share still good or discovered is reported.

The table, one column a setting, today's first: CoACD CPU seconds per object (mean; the sum
over the objects decides a cold dataset's time), hulls per object, label agreement with today
(all candidates of all objects pooled), good share, robustness. A setting is a candidate for the
default when it agrees on >= 97 % of the labels and its robustness is not lower than today's.
--cache keeps the hulls between runs of the benchmark (CoACD's seconds are stored with them).
Besides CoACD's options the settings include another CoACD seed (``seed1``: the noise floor of the
agreement) and V-HACD (``vh*``: decomposition.method "vhacd", needs the ``vhacd`` extra). "trials cpu s"
is the CPU time of each setting's trials (fewer hulls, cheaper contacts); --reference NAME adds each
setting's agreement with NAME's labels (e.g. ``chv256``, hulls that keep their corners).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # CoACD and numpy on one thread each: CPU seconds are a core's

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from dataclasses import asdict, replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pbss_engine.config import load_config  # noqa: E402
from pbss_engine.eval.robustness import robustness  # noqa: E402
from pbss_engine.gripper.registry import load_gripper  # noqa: E402
from pbss_engine.mesh.decompose import (  # noqa: E402
    DecompositionConfig,
    convexity,
    decompose,
    decomposition_key,
    effective_decomposition,
)
from pbss_engine.mesh.load import load_mesh  # noqa: E402
from pbss_engine.orchestration.executors import simulate  # noqa: E402
from pbss_engine.orchestration.run_folder import run_candidates, score_candidates  # noqa: E402
from pbss_engine.trials.scene import prepare_scene  # noqa: E402

EGAD = (ROOT / "../shared/data/egad_eval").resolve()
TODAY = DecompositionConfig(threshold=0.05, max_convex_hull=150, preprocess_mode="auto", resolution=50,
                            preprocess_resolution=50, mcts_nodes=20, mcts_iterations=100, mcts_max_depth=2,
                            max_ch_vertex=64, decimate=True, seed=0, simplify_faces=0, convex_ratio=0.0)
# name -> changes from today's setting
CONFIGS: dict[str, dict[str, Any]] = {
    "today": {},
    "convex.98": {"convex_ratio": 0.98},
    "mcts50x10": {"mcts_iterations": 50, "mcts_nodes": 10},
    "mcts20x10d1": {"mcts_iterations": 20, "mcts_nodes": 10, "mcts_max_depth": 1},
    "thr0.08": {"threshold": 0.08},
    "thr0.12": {"threshold": 0.12},
    "hulls16": {"max_convex_hull": 16},
    "simp3000": {"simplify_faces": 3000},
    "simp1500": {"simplify_faces": 1500},
    "pre30": {"preprocess_mode": "on", "preprocess_resolution": 30},
    "res20": {"resolution": 20},
    "conv.08": {"convex_ratio": 0.98, "threshold": 0.08},
    "conv.12": {"convex_ratio": 0.98, "threshold": 0.12},
    "seed1": {"seed": 1},  # today's setting, another CoACD seed: the noise floor of label agreement
    "seed2": {"seed": 2},
    "vhacd": {"method": "vhacd", "max_convex_hull": 64},
    "vh32": {"method": "vhacd", "max_convex_hull": 32},
    "vh16": {"method": "vhacd", "max_convex_hull": 16},
    "vh64e4": {"method": "vhacd", "max_convex_hull": 64, "vhacd_error": 4.0},
    "vh400k": {"method": "vhacd", "max_convex_hull": 64, "vhacd_resolution": 400_000},
    "vh1m": {"method": "vhacd", "max_convex_hull": 64, "vhacd_resolution": 1_000_000},
    "chv256": {"max_ch_vertex": 256},  # today's, hulls of up to 256 vertices: closer to the surface
    "vh.98": {"method": "vhacd", "max_convex_hull": 64, "convex_ratio": 0.98},
    "fast": {"convex_ratio": 0.98, "simplify_faces": 3000, "mcts_iterations": 50, "mcts_nodes": 10},
    "fast.08": {"convex_ratio": 0.98, "simplify_faces": 3000, "mcts_iterations": 50, "mcts_nodes": 10,
                "threshold": 0.08},
    "fast.12": {"convex_ratio": 0.98, "simplify_faces": 3000, "mcts_iterations": 50, "mcts_nodes": 10,
                "threshold": 0.12},
}


def setting(name: str) -> DecompositionConfig:
    return replace(TODAY, **CONFIGS[name])


def _decompose_job(obj_path: str, opening: float, name: str, cache: str) -> tuple[str, str, float, float, int]:
    """Worker: CoACD for one (object, setting); (object, setting, cpu s, wall s, hulls)."""
    logging.disable(logging.WARNING)
    obj = load_mesh(obj_path, fit_opening=opening)
    cfg = effective_decomposition(obj, setting(name))
    side = Path(cache) / "bench_seconds" / f"{decomposition_key(obj, cfg)}.json"
    c0, t0 = time.process_time(), time.perf_counter()
    dec = decompose(obj, cfg, cache_dir=Path(cache))
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    if dec.cached and side.is_file():
        cpu, wall = json.loads(side.read_text())
    elif not dec.cached:
        side.parent.mkdir(parents=True, exist_ok=True)
        side.write_text(json.dumps([cpu, wall]))
    return Path(obj_path).stem, name, cpu, wall, len(dec.hulls)


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=["A0", "B2", "D1", "E3", "G2"])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--candidates", type=int, default=150, help="candidates simulated per object (seeded subset)")
    ap.add_argument("--robust-grasps", type=int, default=25, help="good grasps per object and setting re-run "
                    "under the perturbations (0: skip robustness)")
    ap.add_argument("--jobs", type=int, default=2, help="CoACD worker processes")
    ap.add_argument("--reference", default="", help="also compare every setting's labels with this one's "
                    "(e.g. a finer decomposition; default: only with today's)")
    ap.add_argument("--cache", default="", help="hull/scene cache kept between runs (default: a temp folder)")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    names = ["today", *[c for c in args.configs if c != "today"]]
    if not EGAD.is_dir():
        print(f"EGAD evaluation set not found at {EGAD}")
        return 1
    gripper = load_gripper("franka_hand")
    opening = gripper.geometry.max_opening
    with tempfile.TemporaryDirectory(prefix="pbss-bench-coacd-") as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp)
        # settings whose pre-CoACD options do not apply to an object give today's hulls: run once
        meshes = {o: load_mesh(EGAD / f"{o}.obj", fit_opening=opening) for o in args.objects}
        same_as: dict[tuple[str, str], str] = {}
        for o in args.objects:
            first: dict[str, str] = {}
            for n in names:
                eff = json.dumps(asdict(effective_decomposition(meshes[o], setting(n))), sort_keys=True)
                same_as[o, n] = first.setdefault(eff, n)
        jobs = [(str(EGAD / f"{o}.obj"), opening, n, str(cache)) for o in args.objects for n in names
                if same_as[o, n] == n]
        dec: dict[tuple[str, str], tuple[float, float, int]] = {}
        t_all = time.perf_counter()
        with ProcessPoolExecutor(args.jobs) as ex:
            for o, n, cpu, wall, hulls in ex.map(_decompose_job, *zip(*jobs, strict=True)):
                dec[o, n] = (cpu, wall, hulls)
                print(f"  {o:4s} {n:12s} CoACD {cpu:6.1f} s cpu {wall:6.1f} s wall {hulls:4d} hulls", flush=True)
        for (o, n), m in same_as.items():
            dec[o, n] = dec[o, m]
        print(f"decompositions: {time.perf_counter() - t_all:.0f} s wall with {args.jobs} workers", flush=True)
        base = load_config(None, {"fit_to_gripper": True, "max_candidates": args.candidates})
        labels: dict[tuple[str, str], list[str]] = {}
        robust: dict[tuple[str, str], tuple[int, int]] = {}
        sim_cpu: dict[tuple[str, str], float] = {}
        convex: dict[str, float] = {}
        for o in args.objects:
            obj = meshes[o]
            convex[o] = convexity(obj.mesh)
            cands = run_candidates(base, obj, gripper)
            for n in names:
                if same_as[o, n] != n:  # the same hulls as an earlier setting: the same labels
                    labels[o, n] = labels[o, same_as[o, n]]
                    sim_cpu[o, n] = sim_cpu[o, same_as[o, n]]
                    if args.robust_grasps:
                        robust[o, n] = robust[o, same_as[o, n]]
                    continue
                cfg = setting(n)
                scene = prepare_scene(obj, gripper, physics=base.physics, decomposition=cfg, cache_dir=cache)
                c0 = time.process_time()  # every thread of this process: the trials' CPU seconds
                trajs = simulate(scene.xml_path, cands, base.trial, workers=2)
                sim_cpu[o, n] = time.process_time() - c0
                res = {r.candidate_id: r for r in score_candidates(cands, trajs, base.metric)}
                labels[o, n] = [res[c.id].outcome.value for c in cands]
                if args.robust_grasps:
                    good = [c for c in cands if res[c.id].outcome.value == "good"][: args.robust_grasps]
                    rob = robustness(obj, gripper, good, physics=base.physics, decomposition=cfg, trial=base.trial,
                                     metric=base.metric, workers=2, cache_dir=cache)
                    robust[o, n] = (int(rob.held.all(axis=0).sum()), len(good))
                agree = sum(a == b for a, b in zip(labels[o, n], labels[o, "today"], strict=True))
                print(f"  {o:4s} {n:12s} agree {agree}/{len(cands)}"
                      + (f" robust {robust[o, n][0]}/{robust[o, n][1]}" if args.robust_grasps else ""), flush=True)
    objs = args.objects
    w = max(12, *(len(n) + 1 for n in names))
    print(f"\nCoACD settings vs today's ({len(objs)} EGAD objects {' '.join(objs)}, franka_hand, "
          f"{args.candidates} candidates each; CoACD on one thread)")
    print(f"{'':24s}" + "".join(f"{n:>{w}s}" for n in names))

    def line(label: str, vals: list[str]) -> None:
        print(f"{label:24s}" + "".join(f"{v:>{w}s}" for v in vals))

    for o in objs:
        line(f"{o} CoACD cpu s (hulls)", [f"{dec[o, n][0]:.1f} ({dec[o, n][2]})" for n in names])
    tot = {n: sum(dec[o, n][0] for o in objs) for n in names}
    line("CoACD cpu s, all", [f"{tot[n]:.1f}" for n in names])
    line("CoACD wall s, all", [f"{sum(dec[o, n][1] for o in objs):.1f}" for n in names])
    line("speed-up vs today", [f"{tot['today'] / max(tot[n], 1e-9):.2f}x" for n in names])
    sim = {n: sum(sim_cpu[o, n] for o in objs) for n in names}
    line("trials cpu s, all", [f"{sim[n]:.1f}" for n in names])
    line("  vs today", [f"{sim['today'] / max(sim[n], 1e-9):.2f}x" for n in names])
    line("hulls per object", [f"{sum(dec[o, n][2] for o in objs) / len(objs):.1f}" for n in names])
    n_all = sum(len(labels[o, "today"]) for o in objs)
    agree = {n: sum(a == b for o in objs for a, b in zip(labels[o, n], labels[o, "today"], strict=True))
             for n in names}
    line("labels agree w/ today", [f"{agree[n] / n_all:.1%}" for n in names])
    line("  worst object", [f"{min(sum(a == b for a, b in zip(labels[o, n], labels[o, 'today'], strict=True)) / len(labels[o, n]) for o in objs):.1%}" for n in names])
    if args.reference:
        ref = args.reference
        agr = {n: sum(a == b for o in objs for a, b in zip(labels[o, n], labels[o, ref], strict=True)) for n in names}
        line(f"labels agree w/ {ref}", [f"{agr[n] / n_all:.1%}" for n in names])
    line("good share", [f"{sum(x == 'good' for o in objs for x in labels[o, n]) / n_all:.1%}" for n in names])
    if args.robust_grasps:
        line("robust (held/good)", [f"{sum(robust[o, n][0] for o in objs) / max(1, sum(robust[o, n][1] for o in objs)):.1%}"
                                    for n in names])
    print("convexity (volume / hull volume): " + ", ".join(f"{o} {convex[o]:.3f}" for o in objs))
    print("settings: " + "; ".join(f"{n}: {CONFIGS[n] or 'the current default'}" for n in names))
    print(f"today = {asdict(TODAY)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
