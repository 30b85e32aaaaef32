"""Candidate sampler throughput on one core, EGAD objects, GPD's point density (3 mm voxels).

    python benchmarks/bench_sampling.py [--gripper franka_hand] [--objects A0 B2 D4 G2] [--repeats 3]
                                        [--baseline b204110 | --baseline none]

Prints, per object: cloud points, samples, viable candidates (outer/inner), seconds (best of
--repeats), candidates per second, mean off-centring after centring and of GPD's middle placement
[mm], the ratio to GPD's C++ candidate generator measured on this machine (~4,800/s, 3 mm voxels)
and to the goal (20,000/s). With --baseline, the same table for the sampler as it was
at that git revision (by default b204110, the sampler before issue 16's second performance round;
88e3df3 is the first vectorised one), timed interleaved with the current one in the same run, the
speed-up between them and whether their candidates are identical.

Every sampler runs once on each object before it is timed (warm-up: numba compiles its kernels or
loads them from its cache on first use), so the cand/s figures exclude start-up. The start-up is
reported on its own: the first call in a fresh process with the kernel cache as it is (cold start),
and with an empty cache (compiling every kernel).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # one core: set before numpy is imported

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # time this checkout's sampler, whichever one is installed

from pbss_engine import sampling  # noqa: E402
from pbss_engine.gripper.registry import load_gripper  # noqa: E402
from pbss_engine.mesh.load import load_mesh  # noqa: E402

EGAD = (ROOT / "../shared/data/egad_eval").resolve()
GPD_PER_S = 4800.0  # GPD's C++ candidate generator on one core here, 3 mm voxels
GOAL_PER_S = 20000.0  # the issue's goal: 4x GPD


def reference_module(rev: str) -> types.ModuleType:
    """The sampler as it was at git revision `rev`, as a module of its own: ``pbss_engine/sampling.py``
    (before the split) or the ``pbss_engine/sampling/`` package, whose imports of itself are
    rewritten to the copy's name. Written to the temp folder, named by the commit, so that numba
    can cache its kernels; the rest of pbss_engine (gripper, transforms, ...) is this checkout's."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], check=True, capture_output=True,
                         text=True).stdout.strip()
    name = f"sampling_at_{sha[:12]}"
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", sha, "pbss_engine/sampling"],
                            check=True, capture_output=True, text=True).stdout.split()
    files = {"__init__.py": "pbss_engine/sampling.py"} if not listed else {
        f.removeprefix("pbss_engine/sampling/"): f for f in listed if f.endswith(".py")}
    folder = Path(tempfile.gettempdir()) / "pbss_bench_reference" / name
    folder.mkdir(parents=True, exist_ok=True)
    for rel, path in files.items():
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{sha}:{path}"], check=True,
                             capture_output=True, text=True).stdout.replace("pbss_engine.sampling", name)
        out = folder / rel
        if not out.is_file() or out.read_text() != src:
            out.write_text(src)
    spec = importlib.util.spec_from_file_location(name, folder / "__init__.py",
                                                  submodule_search_locations=[str(folder)])
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses and the package's own imports look it up
    spec.loader.exec_module(mod)
    return mod


_COLD = """
import logging, sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
from pbss_engine import sampling
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.load import load_mesh
logging.disable(logging.WARNING)
hand = load_gripper({gripper!r}).geometry
obj = load_mesh({obj!r}, fit_opening=hand.max_opening)
cfg = sampling.SamplerConfig(grasp_mode={mode!r})
t1 = time.perf_counter()
sampling.search_candidates(obj.mesh, hand, cfg)
t2 = time.perf_counter()
sampling.search_candidates(obj.mesh, hand, cfg)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def cold_start(obj: Path, gripper: str, mode: str, *, empty_cache: bool) -> tuple[float, float, float]:
    """(import + setup, first call, second call) [s] of the current sampler in a fresh process;
    empty_cache: numba compiles every kernel (NUMBA_CACHE_DIR pointed at an empty folder)."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if empty_cache:
            env["NUMBA_CACHE_DIR"] = tmp
        code = _COLD.format(root=str(ROOT), gripper=gripper, obj=str(obj), mode=mode)
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env)
    a, b, c = (float(v) for v in out.stdout.split())
    return a, b, c


def same_candidates(a: Any, b: Any) -> str:
    """'identical' when both results hold the same candidates (ids, poses, widths), else what differs."""
    ja = [json.dumps(c.to_json()) for c in a.candidates]
    jb = [json.dumps(c.to_json()) for c in b.candidates]
    if ja == jb:
        return "identical"
    return f"DIFFERENT ({len(ja)} vs {len(jb)}, {len(set(ja) ^ set(jb))} not in both)"


def row(name: str, res: Any, best: float) -> str:
    n = len(res.candidates)
    rate = n / best
    off = 1000 * float(np.mean(res.off_centre)) if n else float("nan")
    gpd = 1000 * float(np.mean(res.gpd_off_centre)) if n else float("nan")
    return (f"{name:<10}{res.num_points:>7}{res.num_samples:>8}{res.count('outer'):>7}{res.count('inner'):>7}"
            f"{best:>9.3f}{rate:>9.0f}{off:>8.2f}{gpd:>9.2f}{rate / GPD_PER_S:>8.2f}x{rate / GOAL_PER_S:>7.2f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--gripper", default="franka_hand")
    ap.add_argument("--objects", nargs="+", default=["A0", "B2", "D4", "G2"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--grasp-mode", default="both", choices=["outer", "inner", "both"])
    ap.add_argument("--baseline", default="b204110",
                    help="git revision of the reference sampler (default b204110: before issue 16's second round), or 'none'")
    ap.add_argument("--no-cold-start", action="store_true",
                    help="skip the two fresh-process start-up measurements (one compiles every kernel, ~10 s)")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if not EGAD.is_dir():
        print(f"EGAD evaluation set not found at {EGAD}")
        return 1
    impls: dict[str, Any] = {"current": sampling}
    if args.baseline != "none":
        try:
            impls[args.baseline] = reference_module(args.baseline)
        except (OSError, subprocess.CalledProcessError) as e:
            print(f"reference sampler at '{args.baseline}' unavailable ({e}); timing the current one only")
    grip = load_gripper(args.gripper)
    hand = grip.geometry
    cfgs = {k: m.SamplerConfig(grasp_mode=args.grasp_mode) for k, m in impls.items()}
    cfg = cfgs["current"]
    print(f"gripper {grip.name}, voxel {cfg.voxel * 1000:.0f} mm, {cfg.num_samples} samples x "
          f"{cfg.num_orientations} orientations, mode {cfg.grasp_mode}, one core, best of {args.repeats}")
    head = (f"{'object':<10}{'points':>7}{'samples':>8}{'outer':>7}{'inner':>7}{'seconds':>9}{'cand/s':>9}"
            f"{'off mm':>8}{'GPD off':>9}{'vs GPD':>9}{'vs goal':>8}")
    tot_n = dict.fromkeys(impls, 0)
    tot_t = dict.fromkeys(impls, 0.0)
    tot_cpu = dict.fromkeys(impls, 0.0)
    lines: dict[str, list[str]] = {k: [] for k in impls}
    same: list[str] = []
    for name in args.objects:
        obj = load_mesh(EGAD / f"{name}.obj", fit_opening=hand.max_opening)
        best = dict.fromkeys(impls, float("inf"))
        best_cpu = dict.fromkeys(impls, float("inf"))
        res: dict[str, Any] = {}
        for k, m in impls.items():  # warm-up, untimed: kernels compiled or loaded from the cache
            m.search_candidates(obj.mesh, hand, cfgs[k])
        for _ in range(args.repeats):  # interleaved, so both see the same machine load
            for k, m in impls.items():
                t0, c0 = time.perf_counter(), time.process_time()
                res[k] = m.search_candidates(obj.mesh, hand, cfgs[k])
                best[k] = min(best[k], time.perf_counter() - t0)
                best_cpu[k] = min(best_cpu[k], time.process_time() - c0)
        same.extend(f"{name}: {same_candidates(res['current'], res[k])}" for k in impls if k != "current")
        for k in impls:
            tot_n[k] += len(res[k].candidates)
            tot_t[k] += best[k]
            tot_cpu[k] += best_cpu[k]
            lines[k].append(row(name, res[k], best[k]))
    for k in impls:
        print(f"\n{k}" + (" (reference)" if k != "current" else ""))
        print(head)
        print("-" * len(head))
        print("\n".join(lines[k]))
        print("-" * len(head))
        rate = tot_n[k] / tot_t[k]
        print(f"{'all':<10}{'':>7}{'':>8}{tot_n[k]:>14}{tot_t[k]:>9.3f}{rate:>9.0f}{'':>17}"
              f"{rate / GPD_PER_S:>8.2f}x{rate / GOAL_PER_S:>7.2f}x")
    for k in impls:
        if k != "current":
            rc, rr = tot_n["current"] / tot_t["current"], tot_n[k] / tot_t[k]
            print(f"\ncurrent vs {k}: {rc / rr:.2f}x candidates/s, {tot_t[k] / tot_t['current']:.2f}x less time, "
                  f"{tot_cpu[k] / tot_cpu['current']:.2f}x less CPU time ({tot_cpu['current']:.3f} vs "
                  f"{tot_cpu[k]:.3f} s, best per object: the ratio to trust on a loaded machine), "
                  f"{tot_n['current']} vs {tot_n[k]} candidates")
            print(f"candidates per CPU second: current {tot_n['current'] / tot_cpu['current']:.0f}, "
                  f"{k} {tot_n[k] / tot_cpu[k]:.0f} (goal {GOAL_PER_S:.0f})")
            print("candidates, current vs reference: " + "; ".join(same))
    print("\ntimes above: warm (each sampler ran once per object before timing)")
    if args.no_cold_start:
        return 0
    first = EGAD / f"{args.objects[0]}.obj"
    for empty, what in ((False, "kernel cache as it is"), (True, "empty kernel cache, compiling")):
        setup, call1, call2 = cold_start(first, args.gripper, args.grasp_mode, empty_cache=empty)
        print(f"cold start ({what}), fresh process, {args.objects[0]}: import+setup {setup:.2f} s, "
              f"first call {call1:.2f} s, second {call2:.2f} s -> start-up {call1 - call2:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
