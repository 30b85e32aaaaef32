"""Reading other tools' grasp files, and validating given grasps against `pbss run`, side by side.

Prints: seconds to read a 2,000-grasp file in each format (ACRONYM .h5 and .json, GraspGen JSON,
MultiGripperGrasp JSON, .npy) into g_ref poses, and simulation seconds per trial of `pbss run` on
one object next to `pbss validate` of the same run's candidates (the same stages, so the ratio
should be ~1).

    python benchmarks/bench_interchange.py [--object A0] [--trials 200] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import trimesh

from pbss_engine.config import load_config
from pbss_engine.io.interchange import read_grasps
from pbss_engine.orchestration.run_folder import load_run
from pbss_engine.orchestration.stages import run_stages
from pbss_engine.orchestration.validate import validate_poses
from pbss_engine.transforms import mat_to_quat, quat_to_mat

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"


def grasps(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    t = np.tile(np.eye(4), (n, 1, 1))
    t[:, :3, :3] = quat_to_mat(q / np.linalg.norm(q, axis=1, keepdims=True))
    t[:, :3, 3] = rng.uniform(-0.05, 0.05, (n, 3))
    return t


def files(folder: Path, t: np.ndarray) -> dict[str, Path]:
    n = len(t)
    ok = (np.arange(n) % 2).astype(float)
    out = {"acronym .h5": folder / "a.h5", "acronym .json": folder / "a.json", "graspgen": folder / "g.json",
           "mgg": folder / "m.json", "npy": folder / "p.npy"}
    with h5py.File(out["acronym .h5"], "w") as f:
        f["grasps/transforms"] = t
        f["grasps/qualities/flex/object_in_gripper"] = ok
        f.create_dataset("object/file", data="box.obj", dtype=h5py.string_dtype())
        f["object/scale"] = 1.0
        f.create_dataset("gripper/type", data="panda", dtype=h5py.string_dtype())
    out["acronym .json"].write_text(json.dumps({"transforms": t.tolist(), "quality_flex_object_in_gripper": ok.tolist(),
                                                "object": "box.obj", "object_scale": 1.0, "gripper": "panda"}))
    out["graspgen"].write_text(json.dumps({"object": {"file": "box.obj", "scale": 1.0}, "gripper": "franka_hand",
                                           "grasps": {"transforms": t.tolist(), "object_in_gripper": (ok > 0).tolist()}}))
    pose = np.concatenate([t[:, :3, 3], mat_to_quat(t[:, :3, :3])], axis=1)
    out["mgg"].write_text(json.dumps({"gripper": "franka_panda", "object_id": "box", "pose": pose.tolist(),
                                      "result": ok.astype(int).tolist()}))
    np.save(out["npy"], t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--object", default="A0", help="EGAD evaluation object (default A0)")
    ap.add_argument("--trials", type=int, default=200, help="candidates of the run compared (default 200)")
    ap.add_argument("--workers", type=int, default=0, help="threads, 0 = every core (default 0)")
    ap.add_argument("--grasps", type=int, default=2000, help="grasps per file for the read timings (default 2000)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        print(f"reading {args.grasps} grasps (best of 5)")
        print(f"{'format':16s} {'seconds':>9s}")
        for name, p in files(d, grasps(args.grasps)).items():
            best = float("inf")
            for _ in range(5):
                t0 = time.perf_counter()
                g = read_grasps(p, frame="acronym" if name == "npy" else None, gripper="franka_hand")
                best = min(best, time.perf_counter() - t0)
            assert len(g) == args.grasps
            print(f"{name:16s} {best:9.4f}")

        mesh = DATA / f"{args.object}.obj"
        if not mesh.exists():
            mesh = d / "box.obj"
            trimesh.creation.box((0.04, 0.06, 0.05)).export(mesh)
        cfg = load_config(None, {"object": str(mesh), "gripper": "franka_hand", "max_candidates": args.trials,
                                 "workers": args.workers, "sampler.grasp_mode": "outer"})
        run, _ = run_stages(cfg, out=d / "run")  # the first run also fills the scene cache
        cands = load_run(d / "run").candidates
        poses = np.array([c.gripper_in_object.as_matrix() for c in cands])
        rs = vs = float("inf")
        for k in range(3):  # alternated, best of three: a shared machine's load hits both alike
            run, _ = run_stages(cfg, out=d / f"run{k}")
            v = validate_poses(poses, object_path=mesh, gripper="franka_hand", out=d / f"val{k}", cfg=cfg)
            rs = min(rs, run.timings["simulation"] / run.trials)
            vs = min(vs, v.summary.timings["simulation"] / v.summary.trials)
        print(f"\n{mesh.name}: {run.trials} trials, best of 3 alternated")
        print(f"{'':16s} {'s/trial':>9s}")
        print(f"{'pbss run':16s} {rs:9.5f}")
        print(f"{'pbss validate':16s} {vs:9.5f}   ratio {vs / rs:.2f}")
        print(f"validate total {v.summary.timings['total']:.2f} s (scene {v.summary.timings['scene']:.2f} s)")


if __name__ == "__main__":
    main()
