"""Dataset throughput of ``pbss batch``: ``local`` vs ``ray`` on the same objects, in one run.

Ten EGAD objects (``../shared/data/egad_eval``) with ``franka_hand``, EGAD-style fit, the default
sampler and trial protocol. Each executor runs twice: *cold* (a fresh cache, so CoACD runs for
every object, as on a new dataset) and *warm* (the same cache again, a dataset re-labelled with
new physics or thresholds costs this). Prints objects/hour, trials/s, the ray/local ratio and, for
``local`` (whose workers are this process's children), the share of the cores kept busy.

    python benchmarks/bench_batch.py [--objects A0 A3 ...] [--workers 2] [--max-candidates 0]
                                     [--decomposition default previous] [--executors local] [--phases cold]

--decomposition runs each executor with the current CoACD default and/or the one before issue 16
(``previous``: CoACD on every object, 100 MCTS iterations of 20 nodes, threshold 0.05), or the measured
opt-ins ``conv.08`` (threshold 0.08, convex skip 0.98) and ``vhacd`` (V-HACD, 32 hulls), side by side.
"""

from __future__ import annotations

import argparse
import math
import resource
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from pbss_engine.config import load_config
from pbss_engine.mesh.decompose import DecompositionConfig
from pbss_engine.orchestration.batch import ObjectState, collect_objects, run_batch
from pbss_engine.orchestration.executors import make_executor

# the decomposition default before issue 16 (benchmarks/bench_coacd.py's "today")
PREVIOUS = DecompositionConfig(threshold=0.05, max_convex_hull=150, preprocess_mode="auto", resolution=50,
                               preprocess_resolution=50, mcts_nodes=20, mcts_iterations=100, mcts_max_depth=2,
                               max_ch_vertex=64, decimate=True, seed=0, simplify_faces=0, convex_ratio=0.0)
DECOMPOSITIONS = {"default": DecompositionConfig(), "previous": PREVIOUS,
                  # measured opt-ins (docs/benchmarks.md): CoACD threshold 0.08 + convex skip; V-HACD, 32 hulls
                  "conv.08": DecompositionConfig(threshold=0.08, convex_ratio=0.98),
                  "vhacd": DecompositionConfig(method="vhacd", max_convex_hull=32)}

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"
OBJECTS = ("A0", "A3", "B2", "B4", "C1", "C5", "D1", "E3", "F2", "G2")


def _cpu_seconds() -> float:
    """CPU time of this process and of its children that have ended (user + system)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS))
    ap.add_argument("--workers", type=int, default=0, help="cores (0 = all)")
    ap.add_argument("--max-candidates", type=int, default=0, help="0 = every candidate the sampler finds")
    ap.add_argument("--executors", nargs="+", default=["local", "ray"], choices=["local", "ray"])
    ap.add_argument("--decomposition", nargs="+", default=["default"], choices=list(DECOMPOSITIONS),
                    help="decompositions to compare: the current default, the one before issue 16, the "
                    "measured opt-ins conv.08 and vhacd (default: default)")
    ap.add_argument("--phases", nargs="+", default=["cold", "warm"], choices=["cold", "warm"],
                    help="cold: a fresh cache (CoACD for every object); warm: the same cache again (default: both)")
    args = ap.parse_args()
    paths = [DATA / f"{o}.obj" for o in args.objects]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        print(f"EGAD objects {missing} not in {DATA.resolve()}", file=sys.stderr)
        return 2
    items = collect_objects(paths)
    rows = []
    with tempfile.TemporaryDirectory(prefix="pbss-bench-batch-") as tmp:
        for dname, name in [(d, e) for d in args.decomposition for e in args.executors]:
            base = load_config(None, {"fit_to_gripper": True, "max_candidates": args.max_candidates})
            base = replace(base, decomposition=DECOMPOSITIONS[dname])
            cache = Path(tmp) / f"cache-{dname}-{name}"
            for phase in [p for p in ("cold", "warm") if p in args.phases]:
                out = Path(tmp) / f"{name}-{phase}"
                executor = make_executor(name, workers=args.workers)
                cpu0 = _cpu_seconds()
                t0 = time.perf_counter()
                s = run_batch(base, items, out=out, executor=executor, cache_dir=cache)
                wall = time.perf_counter() - t0
                # the preparation pool is shut down (its processes reaped) when run_batch returns
                busy = (_cpu_seconds() - cpu0) / (wall * executor.cpus) if name == "local" else float("nan")
                done = sum(o.status is ObjectState.DONE for o in s.objects)
                grasps = sum(o.grasps for o in s.objects)
                rows.append((dname, name, phase, done, s.trials, grasps, wall, busy))
                print(f"{dname} {name:5s} {phase}: {done}/{len(items)} objects, {s.trials} trials, {wall:.1f} s",
                      flush=True)
                shutil.rmtree(out)
    print()
    print(f"{'CoACD':9s} {'executor':8s} {'cache':5s} {'objects':>7s} {'trials':>7s} {'grasps':>7s} {'wall s':>7s} "
          f"{'objects/h':>9s} {'trials/s':>8s} {'vs local':>8s} {'vs first':>8s} {'cores busy':>10s}")
    local = {(d, phase): wall for d, name, phase, _, _, _, wall, _ in rows if name == "local"}
    first = {(name, phase): wall for d, name, phase, *_, wall, _ in reversed(rows)}
    for dname, name, phase, done, trials, grasps, wall, busy in rows:
        ratio = f"{local[dname, phase] / wall:.2f}x" if (dname, phase) in local else "-"
        vs_first = f"{first[name, phase] / wall:.2f}x"
        use = "-" if math.isnan(busy) else f"{busy:.0%}"
        print(f"{dname:9s} {name:8s} {phase:5s} {done:7d} {trials:7d} {grasps:7d} {wall:7.1f} {done / wall * 3600:9.0f} "
              f"{trials / wall:8.1f} {ratio:>8s} {vs_first:>8s} {use:>10s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
