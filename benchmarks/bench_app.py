"""``pbss app``'s four speed targets, in headless Chromium (SwiftShader WebGL) on this machine.

    python3 benchmarks/bench_app.py [--trials 10000] [--out /tmp/pbss_bench_app] [--screenshot pbss_viz/docs/app.png]

A synthetic but realistic run of ``--trials`` trials is made once from a real one: a 4 cm box and
franka_hand simulated for 12 candidates by ``run_pipeline``; each of its trials is repeated with
its recorded movement scaled by a log-normal factor (so outcomes spread over good, discovered, bad,
and some trials are marked fallen), and written with the real writers (``save_candidates``,
``save_trajectories``, ``write_results``, ``run.json`` as ``RunFolder.finish`` writes it). The
replay states are the real run's.

Targets (issue 12): first page with the run ready ≤ 3 s; a click on a trial shows its first replay
frame ≤ 1 s; a slider move re-labels every trial and repaints ≤ 200 ms; replay ≥ 30 fps. Beside
them, for the re-label: the reference ``score_candidates`` (Python, per trial) and the server's
vectorised numpy re-label, side by side in one run.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
        "--disable-background-networking"]


def make_run(base: Path, trials: int, seed: int = 0) -> Path:
    """A run folder of ``trials`` trials (one gravity direction) under ``base/recordings/big``."""
    import trimesh

    from pbss_engine.config import load_config
    from pbss_engine.io.candidates import load_candidates, save_candidates
    from pbss_engine.io.results import count_outcomes, write_results
    from pbss_engine.io.run_record import is_finished, read_run_record, write_run_record
    from pbss_engine.io.trajectories import load_trajectories, save_trajectories
    from pbss_engine.metric import MetricConfig
    from pbss_engine.orchestration.run_folder import score_candidates
    from pbss_engine.orchestration.stages import run_pipeline

    small = base / "small"
    if not (small / "run.json").is_file():
        base.mkdir(parents=True, exist_ok=True)
        mesh = base / "box.obj"
        trimesh.creation.box((0.04, 0.04, 0.04)).export(mesh)
        cfg = load_config(None, {"object": str(mesh), "gripper": "franka_hand", "max_candidates": 12,
                                 "sampler.num_samples": 60})
        run_pipeline(cfg, out=small, cache_dir=base / "cache", force=True)
    out = base / "recordings" / "big"
    if is_finished(out) and read_run_record(out).trials == trials:
        return out
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    shutil.copytree(small / "scene", out / "scene")
    cf = load_candidates(small / "candidates.json")
    real = load_trajectories(small / "trajectories.npz")
    rng = np.random.default_rng(seed)
    cands, trajs = [], []
    for i in range(trials):
        k = i % len(real)
        c = cf.candidates[k]
        t = real[k]
        cid = f"{c.id[0]}{i:09x}"
        cands.append(replace(c, id=cid))
        p = t.poses.copy()
        f = float(np.exp(rng.normal(2.2, 1.3)))  # movement ×0.1 … ×1000 of a held box
        p[1:, :3] = p[0, :3] + (p[1:, :3] - p[0, :3]) * f
        if rng.random() < 0.3:  # the first half drifts, the second settles: some become "discovered"
            half = (len(p) - 1) // 2
            p[1 : half + 1, 0] += np.arange(1, half + 1) * 0.0006 * rng.random()
            p[half + 1 :, 0] = p[half, 0]
        trajs.append(replace(t, candidate_id=cid, poses=p, fell=bool(rng.random() < 0.08)))
    save_candidates(out / "candidates.json", cands, object_path=cf.object, gripper_name=cf.gripper, scale=cf.scale)
    save_trajectories(out / "trajectories.npz", trajs)
    run = read_run_record(small)
    metric = MetricConfig()
    results = score_candidates(cands, trajs, metric)
    write_results(out / "results.json", results, metric)
    shutil.copy(small / "config.json", out / "config.json")
    write_run_record(out, replace(run, counts=count_outcomes(results), candidates=len(cands), trials=len(trajs),
                                  scene_xml="scene/scene.xml"))
    return out


def _start(folder: Path) -> tuple[subprocess.Popen[str], str, float]:
    t0 = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    proc = subprocess.Popen([sys.executable, "-m", "pbss_engine.cli", "app", str(folder), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    assert proc.stdout is not None
    for line in proc.stdout:
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m:
            return proc, m.group(1), time.perf_counter() - t0
    raise SystemExit("pbss app printed no URL")


def first_pages(folder: Path, repeats: int) -> list[tuple[float, float]]:
    """(server start-up, first page) [s] of ``repeats`` fresh servers and browsers."""
    from playwright.sync_api import sync_playwright

    out = []
    for _ in range(repeats):
        proc, url, startup = _start(folder.parent)
        try:
            with sync_playwright() as p:
                b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                page = b.new_page(viewport={"width": 1400, "height": 880})
                t0 = time.perf_counter()
                page.goto(url + "?run=big")
                page.wait_for_selector("[data-testid=trial-row]", timeout=60_000)
                page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
                out.append((startup, time.perf_counter() - t0))
                b.close()
        finally:
            proc.terminate()
            proc.wait(10)
    return out


def measure(folder: Path, *, screenshot: Path | None) -> dict[str, object]:
    from playwright.sync_api import sync_playwright

    proc, url, startup = _start(folder.parent)  # a fresh server: the run is indexed on the first request
    res: dict[str, object] = {"startup_s": startup}
    errors: list[str] = []
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = b.new_page(viewport={"width": 1400, "height": 880})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.route("**/*", lambda r: r.continue_() if r.request.url.startswith("http://127.0.0.1:") else r.abort())
            t0 = time.perf_counter()
            page.goto(url + "?run=big")
            page.wait_for_selector("[data-testid=trial-row]", timeout=60_000)
            page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
            res["first_page_s"] = time.perf_counter() - t0
            res["timing"] = page.evaluate("window.pbss.timing")
            res["rows"] = page.evaluate("window.pbss.data.trials.length")
            clicks = []
            for k in range(6):
                page.evaluate("() => { window._t0 = performance.now(); }")
                page.locator("[data-testid=trial-row]").nth(k * 3 + 1).click()
                page.wait_for_function("window.pbss.player.firstFrameShown > window._t0", timeout=30_000)
                clicks.append(page.evaluate("window.pbss.player.firstFrameShown - window._t0") / 1000)
            res["click_first_s"], res["click_median_s"] = clicks[0], statistics.median(clicks[1:])
            time.sleep(3.0)
            res["fps"] = page.evaluate("window.pbss.player.fps")
            moves = page.evaluate("""async () => {
                const el = document.querySelector('[data-testid=slider-pos_th]'); const out = [];
                for (let k = 0; k < 21; k++) {
                  const t0 = performance.now();
                  el.value = String(200 + 30 * k); el.dispatchEvent(new Event('input'));
                  await new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)));
                  out.push(performance.now() - t0);
                }
                return out; }""")
            res["slider_median_ms"], res["slider_max_ms"] = statistics.median(moves), max(moves)
            res["relabel_js_ms"] = page.evaluate("window.pbss.lastRelabelMs")
            res["map_ms"] = page.evaluate("window.pbss.mapMs")
            page.evaluate("window.pbss.player.playing = true")
            time.sleep(2.5)
            res["fps_after_relabel"] = page.evaluate("window.pbss.player.fps")
            if screenshot is not None:
                page.evaluate("() => { document.querySelector('[data-testid=slider-pos_th]').value = '450';"
                              " document.querySelector('[data-testid=slider-pos_th]').dispatchEvent(new Event('input')); }")
                page.locator("[data-testid=trial-row]").nth(2).click()
                time.sleep(1.5)
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(screenshot))
            b.close()
    finally:
        proc.terminate()
        proc.wait(10)
    res["console_errors"] = len(errors)
    return res


def relabel_side_by_side(folder: Path) -> dict[str, float]:
    from pbss_engine.metric import MetricConfig
    from pbss_engine.orchestration.run_folder import load_run, score_candidates
    from pbss_viz.app_data import index_run

    run = load_run(folder)
    m = MetricConfig(pos_th=0.0005)
    t0 = time.perf_counter()
    score_candidates(run.candidates, run.trajectories, m)
    ref = time.perf_counter() - t0
    t0 = time.perf_counter()
    idx = index_run(folder)
    index_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(10):
        idx.relabel_summary(m)
    vec = (time.perf_counter() - t0) / 10
    return {"score_candidates_ms": 1000 * ref, "numpy_relabel_ms": 1000 * vec, "index_s": index_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10_000, help="trials in the synthetic run (default 10000)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/pbss_bench_app"), help="work folder (default /tmp/pbss_bench_app)")
    ap.add_argument("--screenshot", type=Path, default=None, help="save a screenshot of the app here (PNG)")
    ap.add_argument("--repeats", type=int, default=3, help="fresh servers timed for the first page (default 3)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    folder = make_run(args.out, args.trials)
    print(f"run: {folder} ({args.trials} trials, made in {time.perf_counter() - t0:.1f} s)")
    side = relabel_side_by_side(folder)
    r = measure(folder, screenshot=args.screenshot)
    firsts = first_pages(folder, args.repeats - 1) + [(float(r["startup_s"]), float(r["first_page_s"]))]  # type: ignore[arg-type]
    pages = sorted(f for _, f in firsts)
    rows = [
        (f"first page, median of {len(pages)} fresh servers (min … max)",
         f"{statistics.median(pages):.2f} s", f"≤ 3 s   ({pages[0]:.2f} … {pages[-1]:.2f} s)"),
        ("`pbss app` start → URL printed (imports)", f"{r['startup_s']:.2f} s", ""),
        ("first page with the run ready (the run below)", f"{r['first_page_s']:.2f} s", "≤ 3 s"),
        ("  page: script started → trials asked for", f"{r['timing']['open'] / 1000:.2f} s", ""),  # type: ignore[index]
        ("  page: trials fetched and parsed", f"{(r['timing']['fetched'] - r['timing']['open']) / 1000:.2f} s", ""),  # type: ignore[index]
        ("  page: columns, re-label, first paint", f"{(r['timing']['painted'] - r['timing']['fetched']) / 1000:.2f} s", ""),  # type: ignore[index]
        ("click → first replay frame (first click)", f"{r['click_first_s']:.2f} s", "≤ 1 s"),
        ("click → first replay frame (median of 5)", f"{r['click_median_s']:.2f} s", "≤ 1 s"),
        ("slider move: re-label + repaint (median of 21)", f"{r['slider_median_ms']:.0f} ms", "≤ 200 ms"),
        ("slider move: worst of 21", f"{r['slider_max_ms']:.0f} ms", "≤ 200 ms"),
        ("  of which the JS re-label + table/histogram", f"{r['relabel_js_ms']:.1f} ms", ""),
        ("pos_th × rot_th map: 169 re-labels (in 13 tasks)", f"{r['map_ms']:.0f} ms", ""),
        ("replay frame rate", f"{r['fps']:.0f} fps", "≥ 30 fps"),
        ("replay frame rate after the slider moves", f"{r['fps_after_relabel']:.0f} fps", "≥ 30 fps"),
        ("server: index the run (first request)", f"{side['index_s']:.2f} s", ""),
        ("re-label: score_candidates (Python reference)", f"{side['score_candidates_ms']:.0f} ms", ""),
        ("re-label: vectorised numpy (the API)", f"{side['numpy_relabel_ms']:.1f} ms", ""),
    ]
    print(f"\n{'measure':50s} {'value':>10s}  target   ({r['rows']} rows, {r['console_errors']} console errors, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    for name, v, target in rows:
        print(f"{name:50s} {v:>10s}  {target}")


if __name__ == "__main__":
    main()
