"""Trial protocol and contact settings: CPU time against label agreement, side by side in one run.

Every variant re-simulates the same seeded subset of candidates per EGAD object (fitted to the
gripper, CoACD cached) and is compared with today's protocol (``base``, the first column) on the
outcome of every candidate (good, discovered, bad, fall, unstable) and on whether it is kept
(good or discovered). CPU seconds are the process's (every rollout thread), so the table holds on
a shared machine. ``stop`` is the default protocol (``RunConfig.early_stop``): each trial stops
once ``metric.decided`` says its label is decided. ``lost`` is not simulated: it replays
``base``'s trajectories and stops each trial only at the first record after which it can no
longer score good or discovered (the exact half of ``stop``: the steps it alone would save).

    python benchmarks/bench_trials.py [--objects A0 B2 C4 D1 E3 G2 G4] [--trials 150] [--workers 2]
                                      [--variants base hold150 ...]
    python benchmarks/bench_trials.py --pipeline [--objects ...] [--after early_stop=true decomposition.threshold=0.08 ...]

``--pipeline`` instead runs every candidate of each object through ``run_pipeline`` twice, with
``early_stop`` off (full trials, the protocol before it) and on, and prints the paper's time per
valid grasp (sampling + scene − CoACD + simulation + confirmation, wall seconds / valid grasps),
the CPU seconds per valid grasp (every thread) and how many candidates keep their outcome.
``--after KEY=VALUE ...`` sets the second column's config keys instead (default ``early_stop=true``;
values are JSON, e.g. ``decomposition.convex_ratio=0.98``), ``--before`` the first column's (default: none).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from pbss_engine.config import RunConfig, load_config
from pbss_engine.metric import MetricConfig
from pbss_engine.orchestration.run_folder import load_inputs, run_candidates, score_candidates
from pbss_engine.sampling import Candidate
from pbss_engine.trials.runner import Trajectory, TrialConfig, TrialRunner
from pbss_engine.trials.scene import Scene, load_scene, prepare_scene

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"
OBJECTS = ("A0", "B2", "C4", "D1", "E3", "G2", "G4")


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    note: str
    trial: dict[str, object] = dataclasses.field(default_factory=dict)
    opt: dict[str, float] = dataclasses.field(default_factory=dict)  # MjModel.opt fields


VARIANTS = {v.name: v for v in (
    Variant("base", "full trials: close 100, lift 200, hold 200 steps of 2 ms"),
    Variant("stop", "stop once decided (trial.stop_when_decided = the metric; the default)",
            {"stop_when_decided": MetricConfig()}),
    Variant("hold150", "hold 150 steps", {"hold_steps": 150}),
    Variant("hold100", "hold 100 steps", {"hold_steps": 100}),
    Variant("close60", "close 60 steps", {"close_steps": 60}),
    Variant("lift150", "lift 150, hold 150 steps", {"lift_steps": 150, "hold_steps": 150}),
    Variant("ccd", "ccd_iterations 12, ccd_tolerance 1e-4", opt={"ccd_iterations": 12, "ccd_tolerance": 1e-4}),
    Variant("solver", "solver tolerance 1e-6, 20 iterations", opt={"tolerance": 1e-6, "iterations": 20}),
    Variant("nomulti", "one contact per geom pair (MuJoCo's multi-contact CCD off: mjDSBL_MULTICCD)",
            opt={"disableflags": int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)}),
    Variant("stopnm", "stop once decided, and multi-contact CCD off",
            {"stop_when_decided": MetricConfig()}, opt={"disableflags": int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)}),
)}


def decided_stop(traj: Trajectory, trial: TrialConfig, metric: MetricConfig) -> Trajectory:
    """``traj`` cut at the first record after which no continuation can score good or
    discovered (every later interval adds movement ≥ 0 to both means)."""
    if traj.fell or len(traj.poses) < 2:
        return traj
    n_int = trial.nrecord - 1
    half = n_int // 2  # metric.score_poses: the second half starts at record (n - 1) // 2
    dp = np.linalg.norm(np.diff(traj.poses[:, :3], axis=0), axis=1)
    q = traj.poses[:, 3:7]
    dr = 1.0 - np.sum(q[1:] * q[:-1], axis=1) ** 2

    def bound(sum_dp: float, sum_dr: float, n: int) -> float:
        return (metric.w_t * max(0.0, 1.0 - sum_dp / (n * metric.pos_th))
                + metric.w_r * max(0.0, 1.0 - sum_dr / (n * metric.rot_th)))

    for k in range(1, len(dp) + 1):
        s_all = bound(float(dp[:k].sum()), float(dr[:k].sum()), n_int)
        s_half = bound(float(dp[half:k].sum()), float(dr[half:k].sum()), n_int - half) if k > half else 1.0
        if s_all < metric.threshold and s_half < metric.discovered_threshold and k < len(dp):
            return dataclasses.replace(traj, poses=traj.poses[: k + 1], times=traj.times[: k + 1],
                                       contacts=traj.contacts[: k + 1], forces=traj.forces[: k + 1],
                                       steps=trial.close_steps + k * trial.record_every)
    return traj


def simulate_variant(scene_xml: str, cands: list[Candidate], cfg: RunConfig, v: Variant,
                     workers: int) -> tuple[list[Trajectory], float, TrialConfig]:
    scene: Scene = load_scene(scene_xml)
    for k, val in v.opt.items():
        setattr(scene.model.opt, k, val)
    trial = dataclasses.replace(cfg.trial, **{"stop_when_decided": None, **v.trial})  # type: ignore[arg-type]
    runner = TrialRunner(scene, trial, nthread=workers)
    c0 = time.process_time()
    trajs = runner.run(cands)
    return trajs, time.process_time() - c0, trial


def pipeline_table(objects: list[str], workers: int, after: dict[str, object] | None = None,
                   before: dict[str, object] | None = None) -> int:
    import json
    import tempfile

    from pbss_engine.io.trajectories import load_trajectories
    from pbss_engine.orchestration.stages import run_stages

    work = Path(tempfile.mkdtemp(prefix="pbss_bench_trials_"))
    after = {"early_stop": True} if after is None else after
    cols = {False: "full trials", True: "early stop" if after == {"early_stop": True} else "after"}
    tot: dict[bool, list[float]] = {k: [0.0, 0.0, 0.0, 0.0] for k in cols}  # pipeline s, CPU s, valid, steps
    same = [0, 0]
    lines = []
    for o in objects:
        res = {}
        for stop in cols:
            cfg = load_config(None, {"object": str(DATA / f"{o}.obj"), "gripper": "franka_hand", "fit_to_gripper": True,
                                     "workers": workers, **((after if stop else before) or {})})
            c0 = time.process_time()
            summary, results = run_stages(cfg, out=work / f"{o}_{int(stop)}", force=True)
            cpu_s = time.process_time() - c0
            t = summary.timings
            valid = summary.counts["good"] + (summary.confirmation or {}).get("confirmed", 0)
            pipe = t["sampling"] + t["scene"] - t["decomposition"] + t["simulation"] + t["confirmation"]
            rj = json.loads((work / f"{o}_{int(stop)}" / "run.json").read_text())
            steps = sum(x.steps for x in load_trajectories(work / f"{o}_{int(stop)}" / "trajectories.npz", with_qpos=False))
            res[stop] = ([r.outcome.value for r in results], valid, pipe, cpu_s, steps, rj["counts"])
            for i, v in enumerate((pipe, cpu_s, valid, steps)):
                tot[stop][i] += v
        a, b = res[False][0], res[True][0]
        same[0] += sum(x == y for x, y in zip(a, b, strict=True))
        same[1] += len(a)
        lines.append(f"{o:5s} {len(a):6d} " + " ".join(
            f"{res[k][1]:6d} {res[k][2] / max(1, res[k][1]):8.4f} {res[k][3] / max(1, res[k][1]):8.4f} {res[k][4]:9d}" for k in cols)
            + f" {np.mean(np.array(a) == np.array(b)):7.3f}")
        print(f"{o} done", file=sys.stderr, flush=True)
    print(f"run_pipeline on {', '.join(objects)} (franka_hand, fitted, CoACD cached), {workers} workers")
    hdr = (f"{'obj':5s} {'cands':>6s} " + " ".join(f"{'valid':>6s} {'s/grasp':>8s} {'CPU/gr':>8s} {'steps':>9s}" for _ in cols)
           + f" {'same':>7s}")
    if before:
        print("before: " + " ".join(f"{k}={v}" for k, v in before.items()))
    if cols[True] == "after":
        print("after: " + " ".join(f"{k}={v}" for k, v in after.items()))
    print(f"{'':12s} {'--- full trials (before) ---':>34s} {f'--- {cols[True]} (after) ---':>34s}")
    print(hdr)
    print("-" * len(hdr))
    for line in lines:
        print(line)
    print(f"{'all':5s} {same[1]:6d} " + " ".join(
        f"{int(tot[k][2]):6d} {tot[k][0] / tot[k][2]:8.4f} {tot[k][1] / tot[k][2]:8.4f} {int(tot[k][3]):9d}" for k in cols)
        + f" {same[0] / same[1]:7.3f}")
    print("s/grasp: the paper's Table 1 time (wall) per valid grasp; CPU/gr: the process's CPU seconds (every thread, "
          "export included) per valid grasp; same: candidates with the same outcome")
    ratio = (tot[True][0] / tot[True][2]) / (tot[False][0] / tot[False][2])
    print(f"early stop / full trials: time per valid grasp {ratio:.2f}x, CPU per valid grasp "
          f"{(tot[True][1] / tot[True][2]) / (tot[False][1] / tot[False][2]):.2f}x, steps {tot[True][3] / tot[False][3]:.2f}x")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", nargs="*", default=list(OBJECTS), help="EGAD objects (default: the paper table's)")
    ap.add_argument("--trials", type=int, default=150, help="candidates per object, a seeded subset (default 150)")
    ap.add_argument("--workers", type=int, default=2, help="rollout threads (default 2)")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), help=f"among {' '.join(VARIANTS)}")
    ap.add_argument("--after", nargs="*", default=None, metavar="KEY=VALUE",
                    help="with --pipeline: the second column's config keys (default early_stop=true; "
                         "--after alone: the default config)")
    ap.add_argument("--before", nargs="*", default=None, metavar="KEY=VALUE",
                    help="with --pipeline: the first column's config keys (default: none, the default config)")
    ap.add_argument("--pipeline", action="store_true",
                    help="whole runs, early stop off and on: time per valid grasp and label agreement (default: off)")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"EGAD meshes not found at {DATA.resolve()}: this benchmark needs ../shared/data/egad_eval", file=sys.stderr)
        return 2
    if args.pipeline:
        import json

        try:
            after, before = ({k: json.loads(v) for k, v in (a.split("=", 1) for a in pairs)} if pairs is not None else None
                             for pairs in (args.after, args.before))
        except ValueError:
            print("--after and --before take KEY=VALUE pairs with JSON values, e.g. early_stop=true", file=sys.stderr)
            return 2
        return pipeline_table(args.objects, args.workers, after, before)
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        print(f"unknown variants {unknown}: choose among {' '.join(VARIANTS)}", file=sys.stderr)
        return 2
    names = ["base", *[v for v in args.variants if v != "base"], "lost"]
    cpu = {n: 0.0 for n in names}
    steps = {n: 0 for n in names}
    agree = {n: [0, 0, 0] for n in names}  # same outcome, same kept, candidates
    per_object: list[str] = []
    for o in args.objects:
        cfg = load_config(None, {"object": str(DATA / f"{o}.obj"), "gripper": "franka_hand", "fit_to_gripper": True})
        gripper, obj = load_inputs(cfg)
        cands = run_candidates(cfg, obj, gripper)
        if len(cands) > args.trials:
            pick = np.sort(np.random.default_rng(0).choice(len(cands), args.trials, replace=False))
            cands = [cands[i] for i in pick]
        xml = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition).xml_path
        outcomes: dict[str, np.ndarray] = {}
        base_trajs: list[Trajectory] = []
        cpu_base = 0.0
        for n in names:
            if n == "lost":
                trajs = [decided_stop(t, cfg.trial, cfg.metric) for t in base_trajs]
                seconds = cpu_base * sum(t.steps for t in trajs) / max(1, sum(t.steps for t in base_trajs))
            else:
                trajs, seconds, _ = simulate_variant(xml, cands, cfg, VARIANTS[n], args.workers)
                if n == "base":
                    base_trajs, cpu_base = trajs, seconds
            outcomes[n] = np.array([r.outcome.value for r in score_candidates(cands, trajs, cfg.metric)])
            cpu[n] += seconds
            steps[n] += sum(t.steps for t in trajs)
            kept = np.isin(outcomes[n], ("good", "discovered"))
            kept0 = np.isin(outcomes["base"], ("good", "discovered"))
            agree[n][0] += int(np.sum(outcomes[n] == outcomes["base"]))
            agree[n][1] += int(np.sum(kept == kept0))
            agree[n][2] += len(cands)
        b = outcomes["base"]
        per_object.append(f"{o:5s} {len(cands):5d} " + " ".join(
            f"{np.mean(outcomes[n] == b):8.3f}" for n in names)
            + f"   base: good {np.sum(b == 'good')}, discovered {np.sum(b == 'discovered')}, "
              f"bad {np.sum(b == 'bad')}, fall {np.sum(b == 'fall')}")
        print(f"{o} done", file=sys.stderr, flush=True)

    print(f"Trial variants on {', '.join(args.objects)}: {args.trials} candidates each, {args.workers} rollout threads")
    hdr = f"{'variant':9s} {'CPU s':>8s} {'vs base':>8s} {'steps':>9s} {'outcome':>8s} {'kept':>7s}  what"
    print(hdr)
    print("-" * len(hdr))
    for n in names:
        a = agree[n]
        note = VARIANTS[n].note if n in VARIANTS else "base's trajectories stopped once they can no longer be kept"
        print(f"{n:9s} {cpu[n]:8.2f} {cpu[n] / cpu['base']:7.2f}x {steps[n]:9d} {a[0] / a[2]:8.3f} {a[1] / a[2]:7.3f}  {note}")
    print("outcome: share of candidates with base's outcome; kept: with base's kept/not kept (good or discovered)")
    print("lost: CPU s estimated as base's CPU s x the share of steps it keeps")
    print()
    print("outcome agreement per object")
    print(f"{'obj':5s} {'cands':>5s} " + " ".join(f"{n:>8s}" for n in names))
    for line in per_object:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
