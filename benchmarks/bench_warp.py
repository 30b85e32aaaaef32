"""MuJoCo (C, native threads) against MuJoCo Warp on the same candidates, side by side.

Both backends run the same trials through the same code above the simulator interface
(pbss_engine.sim): the same initial states, controls, chunking and scoring. Prints trials/s of
each, the ratio, and how many candidates get the same outcome label from both.

    python3 benchmarks/bench_warp.py                       # the demo mug, 32 candidates, Warp on its default device
    python3 benchmarks/bench_warp.py --device cpu --candidates 16
    python3 benchmarks/bench_warp.py --object ../shared/data/egad_eval/A0.obj --fit --candidates 2048 --warp-batch 4096

On a machine without a CUDA GPU Warp runs on the CPU (slowly: the numbers say whether the
interface works, not how fast Warp is); the first run compiles Warp kernels for minutes
(cached in ~/.cache/warp), so the Warp column is timed after a warm-up chunk.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from pbss_engine.config import load_config
from pbss_engine.errors import PbssError
from pbss_engine.mesh.demo import demo_object
from pbss_engine.orchestration.run_folder import load_inputs, run_candidates, score_candidates
from pbss_engine.sim.backends import make_simulator
from pbss_engine.trials.runner import TrialRunner
from pbss_engine.trials.scene import prepare_scene


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="", help="mesh file (default: the demo mug PBSS generates)")
    ap.add_argument("--fit", action="store_true", help="scale the object to the gripper (EGAD meshes; default off)")
    ap.add_argument("--gripper", default="franka_hand", help="gripper name or MJCF (default franka_hand)")
    ap.add_argument("--candidates", type=int, default=32, help="candidates simulated by both backends (default 32)")
    ap.add_argument("--gravity", default="down", help="trial gravity set: down, five or six (default down)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="native threads of the MuJoCo backend (default: every core)")
    ap.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's, the GPU if any)")
    ap.add_argument("--warp-batch", type=int, default=0,
                    help="trials per Warp batch, i.e. worlds stepped together (default 0 = all trials at once)")
    args = ap.parse_args()
    try:
        import warp as wp
    except ImportError:
        print("bench_warp needs the warp extra: pip install -e '.[warp]'", file=sys.stderr)
        return 2
    wp.config.quiet = True
    with tempfile.TemporaryDirectory() as tmp:
        obj_path = args.object or str(demo_object(Path(tmp)))
        cfg = load_config(None, {"object": obj_path, "gripper": args.gripper, "fit_to_gripper": args.fit,
                                 "max_candidates": args.candidates, "trial.gravity": args.gravity})
        try:
            gripper, obj = load_inputs(cfg)
        except PbssError as e:
            print(f"bench_warp: {e}", file=sys.stderr)
            return 2
        scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition)
        cands = run_candidates(cfg, obj, gripper)
    ntrial = len(cands) * len(cfg.trial.gravity)
    device = wp.get_device(args.device)
    print(f"object {Path(obj_path).name} ({scene.hulls} hulls), gripper {args.gripper}, {len(cands)} candidates, "
          f"{ntrial} trials; MuJoCo on {args.workers} threads ({os.cpu_count()} cores), Warp on {device}")

    mj = TrialRunner(scene, cfg.trial, nthread=args.workers)
    mj.run(cands[:2])  # warm up the thread pool
    t0 = time.perf_counter()
    ref = mj.run(cands)
    t_mj = time.perf_counter() - t0

    wtrial = replace(cfg.trial, batch_size=args.warp_batch or ntrial)
    t0 = time.perf_counter()
    warp = TrialRunner(scene, wtrial, simulator=make_simulator("warp", scene.model, device=args.device))
    warp.run(cands[:1])  # compiles the kernels (minutes the first time, then cached)
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    got = warp.run(cands)
    t_warp = time.perf_counter() - t0

    a = score_candidates(cands, ref, cfg.metric)
    b = score_candidates(cands, got, cfg.metric)
    same = sum(x.outcome is y.outcome for x, y in zip(a, b, strict=True))
    print(f"\n{'backend':34s} {'s':>8s} {'trials/s':>9s} {'steps/s':>10s}")
    for name, el, trajs in ((f"mujoco (C), {args.workers} threads", t_mj, ref), (f"warp on {device}", t_warp, got)):
        print(f"{name:34s} {el:8.2f} {len(trajs) / el:9.2f} {sum(t.steps for t in trajs) / el:10.0f}")
    print(f"\nwarp / mujoco trials/s: {t_mj / t_warp:.3g}x   (warp set-up and first chunk: {t_compile:.1f} s)")
    print(f"outcome labels agree on {same} of {len(a)} candidates ({100 * same / max(1, len(a)):.1f} %)")
    for x, y in zip(a, b, strict=True):
        if x.outcome is not y.outcome:
            print(f"  {x.candidate_id}: mujoco {x.outcome.value}, warp {y.outcome.value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
