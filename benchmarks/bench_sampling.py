"""Candidate sampler throughput on one core, EGAD objects, GPD's point density (3 mm voxels).

    python benchmarks/bench_sampling.py [--gripper franka_hand] [--objects A0 B2 D4 G2] [--repeats 3]
                                        [--baseline b204110 | --baseline none] [--rounds 2]

Prints, per object: cloud points, samples, viable candidates (outer/inner), seconds (best of
--repeats), candidates per second, mean off-centring after centring and of GPD's middle placement
[mm], the ratio to GPD's C++ candidate generator measured on this machine (~4,800/s, 3 mm voxels)
and to the goal (20,000/s). With --baseline, the same table for the sampler as it was
at that git revision (by default b204110, the sampler before issue 16's second performance round;
88e3df3 is the first vectorised one), the speed-up between them and whether their candidates are
identical.

Each sampler is timed in fresh processes of its own (the whole ``pbss_engine`` at its revision,
extracted with ``git archive`` into the temp folder), --rounds of them taking turns so that both
see the same machine load; per object the best of all rounds counts. (A copy of an older sampler
imported beside the current one in one process, as this script did before, came out ~1.05-1.2x
slower than the same code imported as ``pbss_engine``: numba's dispatch of its NamedTuple
arguments took the slow Python path. Measured with the same revision on both sides.)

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
import json  # noqa: E402
import logging  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# time this checkout's sampler, whichever one is installed (a child process: the one it is given)
PACKAGE_ROOT = sys.argv[sys.argv.index("--child-root") + 1] if "--child-root" in sys.argv else str(ROOT)
sys.path.insert(0, PACKAGE_ROOT)

from pbss_engine import sampling  # noqa: E402

try:  # the stage subpackages (e93417c); a child timing an older revision finds the old modules
    from pbss_engine.gripper.registry import load_gripper
    from pbss_engine.mesh.load import load_mesh
except ImportError:
    from pbss_engine.gripper import load_gripper  # type: ignore[attr-defined,no-redef]
    from pbss_engine.mesh import load_mesh  # type: ignore[attr-defined,no-redef]

EGAD = (ROOT / "../shared/data/egad_eval").resolve()
GPD_PER_S = 4800.0  # GPD's C++ candidate generator on one core here, 3 mm voxels
GOAL_PER_S = 20000.0  # the issue's goal: 4x GPD


def reference_root(rev: str) -> Path:
    """The whole ``pbss_engine`` package (and the ``grippers`` folder it reads) as they were at git
    revision `rev`, extracted into the temp folder (named by the commit, kept between runs so that
    numba's cache of its kernels is too)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", rev], check=True, capture_output=True,
                         text=True).stdout.strip()
    folder = Path(tempfile.gettempdir()) / "pbss_bench_reference" / f"pkg_{sha[:12]}"
    if not (folder / "pbss_engine" / "__init__.py").is_file():
        folder.mkdir(parents=True, exist_ok=True)
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", sha, "pbss_engine", "grippers"], check=True,
                             capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=tar, check=True)
    return folder


@dataclass
class Measured:
    """One sampler on one object, as a child process reports it."""

    best: float  # wall-clock seconds, best run
    best_cpu: float  # CPU seconds, best run
    candidates: list[str]  # each candidate's JSON
    num_points: int
    num_samples: int
    outer: int
    inner: int
    off_mm: float  # mean off-centring after centring [mm]
    gpd_mm: float  # ... of GPD's middle placement


def measure_child(args: argparse.Namespace) -> int:
    """The child process: this package (--child-root) timed on every object, as JSON on stdout."""
    grip = load_gripper(args.gripper)
    hand = grip.geometry
    cfg = sampling.SamplerConfig(grasp_mode=args.grasp_mode)
    out = {}
    for name in args.objects:
        obj = load_mesh(EGAD / f"{name}.obj", fit_opening=hand.max_opening)
        res = sampling.search_candidates(obj.mesh, hand, cfg)  # warm-up, untimed
        best = best_cpu = float("inf")
        for _ in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            res = sampling.search_candidates(obj.mesh, hand, cfg)
            best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
        n = len(res.candidates)
        out[name] = asdict(Measured(
            best, best_cpu, [json.dumps(c.to_json()) for c in res.candidates], res.num_points, res.num_samples,
            res.count("outer"), res.count("inner"),
            1000 * float(np.mean(res.off_centre)) if n else float("nan"),
            1000 * float(np.mean(res.gpd_off_centre)) if n else float("nan")))
    print(json.dumps(out))
    return 0


def run_child(root: Path | str, args: argparse.Namespace) -> dict[str, Measured]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child-root", str(root), "--gripper", args.gripper,
           "--grasp-mode", args.grasp_mode, "--repeats", str(args.repeats), "--objects", *args.objects]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
    return {k: Measured(**v) for k, v in json.loads(out).items()}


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


def same_candidates(a: Measured, b: Measured) -> str:
    """'identical' when both runs hold the same candidates (ids, poses, widths), else what differs."""
    if a.candidates == b.candidates:
        return "identical"
    return f"DIFFERENT ({len(a.candidates)} vs {len(b.candidates)}, {len(set(a.candidates) ^ set(b.candidates))} not in both)"


def row(name: str, res: Measured) -> str:
    rate = len(res.candidates) / res.best
    return (f"{name:<10}{res.num_points:>7}{res.num_samples:>8}{res.outer:>7}{res.inner:>7}"
            f"{res.best:>9.3f}{rate:>9.0f}{res.off_mm:>8.2f}{res.gpd_mm:>9.2f}{rate / GPD_PER_S:>8.2f}x"
            f"{rate / GOAL_PER_S:>7.2f}x")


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
    ap.add_argument("--rounds", type=int, default=2,
                    help="fresh processes per sampler, taking turns with the other's (default 2); "
                         "each times --repeats runs per object")
    ap.add_argument("--child-root", help=argparse.SUPPRESS)  # internal: the package a child process times
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if not EGAD.is_dir():
        print(f"EGAD evaluation set not found at {EGAD}")
        return 1
    if args.child_root:
        return measure_child(args)
    roots: dict[str, Path | str] = {"current": ROOT}
    if args.baseline != "none":
        try:
            roots[args.baseline] = reference_root(args.baseline)
        except (OSError, subprocess.CalledProcessError) as e:
            print(f"reference sampler at '{args.baseline}' unavailable ({e}); timing the current one only")
    grip = load_gripper(args.gripper)
    cfg = sampling.SamplerConfig(grasp_mode=args.grasp_mode)
    print(f"gripper {grip.name}, voxel {cfg.voxel * 1000:.0f} mm, {cfg.num_samples} samples x "
          f"{cfg.num_orientations} orientations, mode {cfg.grasp_mode}, one core, best of {args.repeats} "
          f"x {args.rounds} fresh processes per sampler")
    found: dict[str, dict[str, Measured]] = {}
    keys = list(roots)
    for r in range(args.rounds):  # taking turns, so that both see the same machine load
        for k in keys if r % 2 == 0 else keys[::-1]:
            got = run_child(roots[k], args)
            for name, m in got.items():
                old = found.setdefault(k, {}).get(name)
                if old is not None:
                    m.best, m.best_cpu = min(m.best, old.best), min(m.best_cpu, old.best_cpu)
                found[k][name] = m
    head = (f"{'object':<10}{'points':>7}{'samples':>8}{'outer':>7}{'inner':>7}{'seconds':>9}{'cand/s':>9}"
            f"{'off mm':>8}{'GPD off':>9}{'vs GPD':>9}{'vs goal':>8}")
    tot_n = dict.fromkeys(roots, 0)
    tot_t = dict.fromkeys(roots, 0.0)
    tot_cpu = dict.fromkeys(roots, 0.0)
    lines: dict[str, list[str]] = {k: [] for k in roots}
    same: list[str] = []
    for name in args.objects:
        same.extend(f"{name}: {same_candidates(found['current'][name], found[k][name])}" for k in roots if k != "current")
        for k in roots:
            m = found[k][name]
            tot_n[k] += len(m.candidates)
            tot_t[k] += m.best
            tot_cpu[k] += m.best_cpu
            lines[k].append(row(name, m))
    for k in roots:
        print(f"\n{k}" + (" (reference)" if k != "current" else ""))
        print(head)
        print("-" * len(head))
        print("\n".join(lines[k]))
        print("-" * len(head))
        rate = tot_n[k] / tot_t[k]
        print(f"{'all':<10}{'':>7}{'':>8}{tot_n[k]:>14}{tot_t[k]:>9.3f}{rate:>9.0f}{'':>17}"
              f"{rate / GPD_PER_S:>8.2f}x{rate / GOAL_PER_S:>7.2f}x")
    for k in roots:
        if k != "current":
            rc, rr = tot_n["current"] / tot_t["current"], tot_n[k] / tot_t[k]
            print(f"\ncurrent vs {k}: {rc / rr:.2f}x candidates/s, {tot_t[k] / tot_t['current']:.2f}x less time, "
                  f"{tot_cpu[k] / tot_cpu['current']:.2f}x less CPU time ({tot_cpu['current']:.3f} vs "
                  f"{tot_cpu[k]:.3f} s, best per object: the ratio to trust on a loaded machine), "
                  f"{tot_n['current']} vs {tot_n[k]} candidates")
            print(f"candidates per CPU second: current {tot_n['current'] / tot_cpu['current']:.0f}, "
                  f"{k} {tot_n[k] / tot_cpu[k]:.0f} (goal {GOAL_PER_S:.0f})")
            print("candidates, current vs reference: " + "; ".join(same))
    print("\ntimes above: warm (each sampler ran once per object before timing, in each process)")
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
