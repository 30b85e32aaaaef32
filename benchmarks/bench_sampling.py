"""Candidate sampler throughput on one core, EGAD objects, GPD's point density (3 mm voxels).

    python benchmarks/bench_sampling.py [--gripper franka_hand] [--objects A0 B2 D4 G2] [--repeats 3]

Prints, per object: cloud points, samples, viable candidates (outer/inner), seconds (best of
--repeats), candidates per second, mean off-centring after centring and of GPD's middle placement
[mm], and the ratio to GPD's C++ candidate generator measured on this machine (~4,800/s, 3 mm voxels).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core: set before numpy is imported

import argparse  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from pbss_engine.gripper import load_gripper  # noqa: E402
from pbss_engine.mesh import load_mesh  # noqa: E402
from pbss_engine.sampling import SamplerConfig, search_candidates  # noqa: E402

EGAD = (Path(__file__).resolve().parents[1] / "../shared/data/egad_eval").resolve()
GPD_PER_S = 4800.0  # GPD's C++ candidate generator on one core here, 3 mm voxels


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gripper", default="franka_hand")
    ap.add_argument("--objects", nargs="+", default=["A0", "B2", "D4", "G2"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--grasp-mode", default="both", choices=["outer", "inner", "both"])
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if not EGAD.is_dir():
        print(f"EGAD evaluation set not found at {EGAD}")
        return 1
    grip = load_gripper(args.gripper)
    hand = grip.geometry
    cfg = SamplerConfig(grasp_mode=args.grasp_mode)
    print(f"gripper {grip.name}, voxel {cfg.voxel * 1000:.0f} mm, {cfg.num_samples} samples x "
          f"{cfg.num_orientations} orientations, mode {cfg.grasp_mode}, one core")
    head = (f"{'object':<7}{'points':>7}{'samples':>8}{'outer':>7}{'inner':>7}{'seconds':>9}{'cand/s':>9}"
            f"{'off mm':>8}{'GPD off':>9}{'vs GPD':>8}")
    print(head)
    print("-" * len(head))
    tot_n = 0
    tot_t = 0.0
    for name in args.objects:
        obj = load_mesh(EGAD / f"{name}.obj", fit_opening=hand.max_opening)
        best = float("inf")
        res = None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = search_candidates(obj.mesh, hand, cfg)
            best = min(best, time.perf_counter() - t0)
        assert res is not None
        n = len(res.candidates)
        tot_n += n
        tot_t += best
        rate = n / best
        off = 1000 * float(np.mean(res.off_centre)) if n else float("nan")
        gpd = 1000 * float(np.mean(res.gpd_off_centre)) if n else float("nan")
        print(f"{name:<7}{res.num_points:>7}{res.num_samples:>8}{res.count('outer'):>7}{res.count('inner'):>7}"
              f"{best:>9.3f}{rate:>9.0f}{off:>8.2f}{gpd:>9.2f}{rate / GPD_PER_S:>7.2f}x")
    print("-" * len(head))
    rate = tot_n / tot_t
    print(f"{'all':<7}{'':>7}{'':>8}{tot_n:>14}{tot_t:>9.3f}{rate:>9.0f}{'':>17}{rate / GPD_PER_S:>7.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
