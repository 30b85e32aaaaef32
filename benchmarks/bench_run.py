"""Trial throughput on one EGAD object, measured side by side in one run.

Prints: time per valid grasp from sampling to export, trials/s and physics steps/s of PBSS's
runner (threads and processes backends), and the same scene's trials rolled out by bare
``mujoco.rollout`` (one call, every trial's full control sequence, no chunking, no early stop)
and stepped by ``mujoco.batch.Batch`` (one call per step for all trials).

    python benchmarks/bench_run.py [--object A0] [--trials 400] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout

from pbss_engine.config import load_config
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.orchestration.executors import SimScene, make_executor
from pbss_engine.orchestration.run_folder import prepare_object
from pbss_engine.orchestration.stages import run_pipeline, unit_size
from pbss_engine.sampling import sample_candidates
from pbss_engine.trials.runner import CONTROL_SPEC, TrialRunner
from pbss_engine.trials.scene import prepare_scene

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"


def bare_rollout(runner: TrialRunner, cands: list, nthread: int) -> tuple[float, int]:
    states = []
    controls = []
    for c in cands:
        s, anchor = runner.initial_state(c)
        states.append(s)
        controls.append(runner.control_sequence(c, anchor))
    st0, ctl = np.array(states), np.array(controls)
    datas = [mujoco.MjData(runner.model) for _ in range(nthread)]
    t0 = time.perf_counter()
    rollout.rollout(runner.model, datas, st0, ctl, control_spec=CONTROL_SPEC, persistent_pool=nthread > 1)
    return time.perf_counter() - t0, len(cands) * runner.cfg.nstep


def batch_stepping(runner: TrialRunner, cands: list, nthread: int) -> tuple[float, int]:
    """The same trials on ``mujoco.batch.Batch``: one ``step()`` call per physics step for all
    simulations at once (the controls change every step), full length, no early stop."""
    from mujoco import batch as mjbatch

    m = runner.model
    n = len(cands)
    b = mjbatch.Batch(m, nsim=n, nthread=nthread)
    qpos, qvel = b.bind("qpos"), b.bind("qvel")
    ctrl, eq = b.bind("ctrl"), b.bind("eq_active")
    mpos, mquat = b.bind("mocap_pos"), b.bind("mocap_quat")
    controls = []
    for i, c in enumerate(cands):
        s, anchor = runner.initial_state(c)
        qpos[i] = s[1 : 1 + m.nq]
        qvel[i] = 0.0
        controls.append(runner.control_sequence(c, anchor))
    ctl = np.array(controls)
    nu, neq = m.nu, m.neq
    t0 = time.perf_counter()
    for k in range(runner.cfg.nstep):
        ctrl[:] = ctl[:, k, :nu]
        eq[:] = ctl[:, k, nu : nu + neq] > 0.5
        mpos[:] = ctl[:, k, nu + neq : nu + neq + 3 * m.nmocap].reshape(n, m.nmocap, 3)
        mquat[:] = ctl[:, k, nu + neq + 3 * m.nmocap :].reshape(n, m.nmocap, 4)
        b.step()
    return time.perf_counter() - t0, n * runner.cfg.nstep


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--object", default="A0")
    ap.add_argument("--gripper", default="franka_hand")
    ap.add_argument("--trials", type=int, default=400)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    mesh = DATA / f"{args.object}.obj"
    if not mesh.exists():
        print(f"EGAD mesh {mesh} not found: this benchmark needs ../shared/data/egad_eval", file=sys.stderr)
        return 2
    cfg = load_config(None, {"object": str(mesh), "gripper": args.gripper, "fit_to_gripper": True,
                             "workers": args.workers})
    gripper = load_gripper(cfg.gripper)
    obj = prepare_object(cfg, gripper)
    t0 = time.perf_counter()
    scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition)
    print(f"machine: {os.cpu_count()} cores; object {args.object} ({scene.hulls} hulls, {scene.mass_kg * 1000:.0f} g), "
          f"gripper {args.gripper}; scene {'cached' if scene.cached else f'built in {time.perf_counter() - t0:.1f} s'}")
    cands = sample_candidates(obj.mesh, gripper.geometry, cfg.sampler, rng=np.random.default_rng(0))
    pick = np.random.default_rng(1).choice(len(cands), min(args.trials, len(cands)), replace=False)
    cands = [cands[i] for i in sorted(pick)]
    runner = TrialRunner(scene, cfg.trial, nthread=args.workers)
    runner.run(cands[:8])  # warm up

    rows = []
    t_bare, steps_bare = bare_rollout(runner, cands, args.workers)
    rows.append(("bare mujoco.rollout (full 500 steps, no early stop)", t_bare, len(cands), steps_bare))
    t_batch, steps_batch = batch_stepping(runner, cands, args.workers)
    rows.append(("mujoco.batch.Batch, a step() call per step (full length)", t_batch, len(cands), steps_batch))
    for backend in ("threads", "processes"):
        t0 = time.perf_counter()  # a run's units through its executor (process start-up included)
        executor = make_executor(backend, workers=args.workers)
        step = unit_size(cfg)
        futures = [executor.submit_chunk(SimScene(scene.xml_path, cfg.trial), cands[i : i + step])
                   for i in range(0, len(cands), step)]
        trajs = [t for f in futures for t in f.result()[0]]
        executor.close()
        el = time.perf_counter() - t0
        rows.append((f"PBSS runner, {backend} executor", el, len(trajs), sum(t.steps for t in trajs)))
    t1 = time.perf_counter()
    ref = TrialRunner(scene, cfg.trial, nthread=1).run(cands)
    rows.append(("PBSS runner, hst (1 thread)", time.perf_counter() - t1, len(ref), sum(t.steps for t in ref)))

    print(f"\n{'path':55s} {'s':>7s} {'trials/s':>9s} {'steps/s':>10s} {'vs bare':>8s}")
    base_rate = rows[0][2] / rows[0][1]
    for name, el, n, steps in rows:
        print(f"{name:55s} {el:7.2f} {n / el:9.1f} {steps / el:10.0f} {n / el / base_rate:7.2f}x")
    fell = sum(t.fell for t in ref)
    print(f"\n{fell} of {len(ref)} trials fell and stopped early; trials/s ratio vs bare rollout counts that saving,"
          " steps/s shows the per-step overhead of chunking")

    with tempfile.TemporaryDirectory() as tmp:
        full = load_config(None, {"object": str(mesh), "gripper": args.gripper, "fit_to_gripper": True,
                                  "workers": args.workers})
        s = run_pipeline(full, out=Path(tmp) / "run")
        t = s.timings
        valid = s.counts["good"] + s.counts["discovered"]
        print(f"\nfull run: {s.candidates} candidates, {s.trials} trials, {valid} valid "
              f"(good {s.counts['good']}, discovered {s.counts['discovered']}, bad {s.counts['bad']}, fall {s.counts['fall']})")
        print(f"  sampling {t['sampling']:.2f} s, scene {t['scene']:.2f} s (CoACD {t['decomposition']:.1f} s, cached apart), "
              f"simulation {t['simulation']:.2f} s, export {t['export']:.2f} s")
        print(f"  time per valid grasp (sampling start to end of validation): {t['per_valid_grasp']:.4f} s on {args.workers} cores "
              f"= {t['per_valid_grasp'] * args.workers:.4f} core-s  (paper: 0.1487 s on 16 threads = 2.38 thread-s; goal 0.02 s)")
        print(f"  trials/s {s.trials / t['simulation']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
