"""Video export: wall time, peak memory and frame size of `pbss video`, side by side in one run.

Builds one run of a 22 cm aluminium bar at friction 0.12 under six gravity directions (good, failed
and discovered trials, like ``pbss_viz/docs/make_media.sh``) and renders it, each case in a fresh
process whose peak resident memory (with its ffmpeg encoder) is sampled from /proc:

- ``--grid 3`` on ``--trials`` trials, the per-trial montage (before: one 1920 x (480 · rows) frame;
  now: pages of at most 3840 x 2160);
- ``--preset paper`` on the same selection (one cell per candidate);
- ``--preset paper`` on ``--cells`` candidates of a second run under gravity "down" (a large
  selection: five 4K pages for 100 cells).

``--baseline SRC`` runs the ``--grid 3`` case again with another checkout's ``pbss_viz`` first on
``PYTHONPATH`` (e.g. a worktree of the commit before the change), so old and new are measured on
the same machine in the same run.

    python benchmarks/bench_media.py [--trials 102] [--cells 100] [--baseline /path/to/old/checkout]
                                     [--only all|grid|preset] [--work DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def build(work: Path, *, gravity: str, candidates: int, name: str) -> Path:
    import trimesh

    from pbss_engine.config import load_config
    from pbss_engine.orchestration.run_folder import config_digest, finished_digest
    from pbss_engine.orchestration.stages import run_pipeline

    mesh = work / "bar.obj"
    if not mesh.exists():
        trimesh.creation.box((0.22, 0.03, 0.03)).export(mesh)
    cfg = load_config(None, {"object": str(mesh), "gripper": "franka_hand", "max_candidates": candidates,
                             "sampler.num_samples": 400, "trial.gravity": gravity, "physics.material": "aluminium",
                             "physics.friction": 0.12})
    out = work / name
    if finished_digest(out) != config_digest(cfg):  # a --work folder keeps its runs
        run_pipeline(cfg, out=out, cache_dir=work / "cache", force=True)
    return out


def _tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants now (Linux /proc), 0 once it is gone."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            status = Path(f"/proc/{p}/status").read_text()
            total += next(int(line.split()[1]) * 1024 for line in status.splitlines() if line.startswith("VmRSS:"))
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, StopIteration, ValueError):
            continue
    return total


def measure(args: list[str], *, src: Path, cwd: Path) -> tuple[float, float]:
    """(wall s, peak resident memory [MiB] of the whole process tree — the ffmpeg encoder is a
    child process) of ``pbss ARGS`` run with ``src`` first on the path, from ``cwd`` (not a checkout:
    ``python -m`` puts the working folder first on the path)."""
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl", PYTHONPATH=str(src))
    peak = 0
    with tempfile.TemporaryFile("w+") as ferr:
        t0 = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "pbss_engine.cli", *args], env=env, stdout=subprocess.DEVNULL,
                                stderr=ferr, cwd=cwd)
        while proc.poll() is None:
            peak = max(peak, _tree_rss(proc.pid))
            time.sleep(0.1)
        wall = time.perf_counter() - t0
        ferr.seek(0)
        err = ferr.read()
    if proc.returncode:
        raise SystemExit(f"pbss {' '.join(args)} failed ({proc.returncode}): {err.strip()[-400:]}")
    return wall, peak / 2**20


def frame_sizes(folder: Path) -> str:
    import imageio.v2 as imageio

    sizes = []
    files = sorted(folder.glob("*.mp4"))
    for f in files:
        r: Any = imageio.get_reader(str(f), format="FFMPEG")
        w, h = r.get_meta_data()["size"]
        r.close()
        sizes.append(f"{w}x{h}")
    uniq = sorted(set(sizes))
    return f"{len(files)} file(s) {'/'.join(uniq)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=102, help="trials in the --grid 3 montage (default: 102)")
    ap.add_argument("--cells", type=int, default=100, help="candidates in the large preset export (default: 100)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout to time the --grid 3 case with (default: none)")
    ap.add_argument("--work", type=Path, default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--only", choices=("all", "grid", "preset"), default="all",
                    help="which cases to run: the --grid montages, the presets or all (default: all)")
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="pbss-bench-media-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    six = build(work, gravity="six", candidates=-(-a.trials // 6), name="six")
    down = build(work, gravity="down", candidates=a.cells, name="down")
    print(f"runs built in {time.perf_counter() - t0:.0f} s: {six} ({a.trials} trials), {down} ({a.cells} candidates)")
    cases = [
        ("grid 3, per trial", ["video", str(six), "--max-trials", str(a.trials), "--grid", "3"], "grid", ROOT),
        ("preset paper", ["video", str(six), "--max-trials", str(a.trials), "--preset", "paper"], "paper", ROOT),
        (f"preset paper, {a.cells} cells", ["video", str(down), "--preset", "paper"], "paper100", ROOT),
    ]
    if a.baseline is not None:
        cases.insert(0, ("grid 3, baseline", ["video", str(six), "--max-trials", str(a.trials), "--grid", "3"],
                         "baseline", a.baseline.resolve()))
    cases = [c for c in cases if a.only == "all" or (a.only == "grid") == ("--grid" in c[1])]
    print(f"{'case':32} {'wall s':>8} {'tree MiB':>9}  output   (tree: peak resident memory of pbss + its ffmpeg, "
          "sampled every 0.1 s)")
    for label, argv, tag, src in cases:
        out = work / tag
        out.mkdir(exist_ok=True)
        for old in out.iterdir():
            old.unlink()
        target = ["--out", str(out / "grid.mp4")] if "--grid" in argv else ["--out", str(out)]
        wall, tree = measure([*argv, *target], src=src, cwd=work)
        print(f"{label:32} {wall:8.1f} {tree:9.0f}  {frame_sizes(out)}", flush=True)


if __name__ == "__main__":
    main()
