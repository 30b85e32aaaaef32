"""``pbss app`` in a real headless Chromium (Debian's, driven by Playwright, WebGL through SwiftShader).

The app runs as a ``pbss`` child process on a free port of 127.0.0.1 over a folder holding a real
run (12 good trials) and its hand-labelled copy (good, fall, discovered). Every request the page
makes outside 127.0.0.1 is aborted and fails the test, and so does any console error.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_viz_browser import CHROMIUM, _start, _stop
from test_viz_logging import build_runs

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]
ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
        "--disable-background-networking", "--autoplay-policy=no-user-gesture-required"]
FAILED = {"bad", "fall", "unstable"}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Path:
    runs = build_runs(tmp_path_factory.mktemp("viz"))
    root = tmp_path_factory.mktemp("recordings")
    shutil.copytree(runs["run"], root / "box")
    shutil.copytree(runs["labelled"], root / "labelled")
    (root / "damaged").mkdir()
    (root / "damaged" / "run.json").write_text("{half written")
    return root


@pytest.fixture(scope="module")
def app_url(served: Path) -> Iterator[str]:
    root = served
    proc, url = _start("app", str(root), "--no-browser", "--serve-for", "600")
    try:
        yield url
    finally:
        _stop(proc)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


class Page:
    """A page that may reach only 127.0.0.1 and records console errors and outside requests."""

    def __init__(self, browser: object) -> None:
        self.page = browser.new_page(viewport={"width": 1400, "height": 880})  # type: ignore[attr-defined]
        self.errors: list[str] = []
        self.outside: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))

        def route(r: object) -> None:
            url = r.request.url  # type: ignore[attr-defined]
            if url.startswith("http://127.0.0.1:"):
                r.continue_()  # type: ignore[attr-defined]
            else:
                self.outside.append(url)
                r.abort()  # type: ignore[attr-defined]

        self.page.route("**/*", route)

    def check_clean(self) -> None:
        assert self.outside == [], self.outside
        assert self.errors == [], self.errors


def _api(url: str, path: str) -> dict[str, object]:
    with urllib.request.urlopen(url.rstrip("/") + path, timeout=30) as r:
        return json.loads(r.read())  # type: ignore[no-any-return]


def _canvas(page: object) -> np.ndarray:
    import imageio.v2 as imageio

    png = page.locator("[data-testid=replay]").screenshot()  # type: ignore[attr-defined]
    return np.asarray(imageio.imread(io.BytesIO(png)))[..., :3].astype(int)


def _scrubbed(page: object, value: int) -> tuple[np.ndarray, str]:
    """The replay canvas and phase once the scrubber is at ``value`` (0–1000) and a frame is drawn."""
    n = page.evaluate(f"""(() => {{ const s = document.querySelector('[data-testid=scrub]'); s.value = {value};
        s.dispatchEvent(new Event('input')); return window.pbss.player.frames; }})()""")  # type: ignore[attr-defined]
    page.wait_for_function(f"window.pbss.player.frames > {n} + 1", timeout=20_000)  # type: ignore[attr-defined]
    return _canvas(page), page.inner_text("[data-testid=phase]")  # type: ignore[attr-defined]


def _outcomes(page: object) -> list[str]:
    return page.eval_on_selector_all("[data-testid=trial-row]", "rs => rs.map(r => r.dataset.outcome)")  # type: ignore[attr-defined,no-any-return]


def test_filter_to_failed_click_a_row_and_see_the_replay_move(app_url: str, browser: object) -> None:
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=labelled")
    page.wait_for_selector("[data-testid=trial-row]")
    assert sorted(_outcomes(page)) == ["discovered", "fall", "good"]
    page.click("[data-testid=chip-failed]")
    page.wait_for_function("document.querySelectorAll('[data-testid=trial-row]').length === 1")
    assert _outcomes(page) == ["fall"]
    page.click("[data-testid=trial-row]")
    page.wait_for_function("window.pbss.player.firstFrameShown > 0", timeout=20_000)
    assert page.evaluate("window.pbss.player.playing"), "the replay does not play by itself"
    # two moments of the trial, picked with the scrubber (it pauses the player): on a loaded
    # machine a timed pair of screenshots can land on the same frame of this short trial
    a, phase_a = _scrubbed(page, 250)
    b, phase_b = _scrubbed(page, 750)
    buckets = np.unique(a.reshape(-1, 3) // 8, axis=0)
    assert a.std() > 10 and len(buckets) >= 12, "the replay canvas shows no scene"
    assert np.abs(a - b).mean() > 0.2 and phase_a != phase_b, "the replay does not move"
    orange = ((a[..., 0] > 200) & (a[..., 1] > 40) & (a[..., 1] < 140) & (a[..., 2] < 60)).sum()
    assert orange > 20, "no contact points or force arrows visible at the default zoom"
    assert "fall" in page.inner_text("[data-testid=replay-title]") or "fall" in phase_b
    # next failed from the keyboard stays on a failed trial; the URL names the trial
    page.keyboard.press("n")
    assert "trial=" in page.url
    page.close()
    p.check_clean()


def test_drag_a_slider_and_see_counts_and_colours_change(served: Path, app_url: str, browser: object) -> None:
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=box")
    page.wait_for_selector("[data-testid=trial-row]")
    assert set(_outcomes(page)) == {"good"}
    before = page.inner_text("[data-testid=count-good]")
    swatches = "s => s.map(e => getComputedStyle(e).backgroundColor)"
    colours_before = page.eval_on_selector_all("[data-testid=trial-row] .sw", swatches)
    box = page.locator("[data-testid=slider-pos_th]").bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] / 2, y)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] * 0.12, y, steps=8)  # pos_th down to about 1/6 of the run's
    page.mouse.up()
    after = page.inner_text("[data-testid=count-good]")
    assert before == "good 12" and after != before
    assert set(_outcomes(page)) != {"good"}, "no row changed its outcome"
    colours = page.eval_on_selector_all("[data-testid=trial-row] .sw", swatches)
    assert set(colours_before) == {"rgb(40, 200, 60)"} and colours != colours_before, "no row changed colour"
    # the page re-labels in JavaScript: the server's numpy re-label agrees exactly
    m = page.evaluate("window.pbss.metric")
    q = "&".join(f"{k}={m[k]!r}" for k in ("pos_th", "rot_th", "threshold", "discovered_threshold", "w_t"))
    server = _api(app_url, "/api/runs/box/relabel?" + q)
    page_counts = page.evaluate("window.pbss.counts")
    assert [server["counts"][o] for o in ("fall", "bad", "good", "discovered", "unstable")] == page_counts  # type: ignore[index]
    flipped = page.evaluate("window.pbss.flipped.map(f => f.id)")
    assert flipped == server["flipped_ids"] and len(flipped) == 12 - int(after.split()[1])
    # and so does each row's reason (metric.explain's decisions) under these thresholds
    from pbss_viz.app_data import index_run, metric_from_query

    idx = index_run(served / "box")
    why = idx.reasons(idx.relabel(metric_from_query(idx.metric, {k: repr(m[k]) for k in ("pos_th", "rot_th", "threshold", "discovered_threshold", "w_t")}))["code"])
    want = {f"{idx.ids[c]}/g{g}": w for c, g, w in zip(idx.cand, idx.gravity, why, strict=True)}
    shown = page.eval_on_selector_all("[data-testid=trial-row]", "rs => rs.map(r => [r.children[1].textContent + '/' + r.children[3].textContent, r.querySelector('[data-testid=row-why]').textContent.replace(/ [✓✗]$/, '')])")
    assert len(shown) == 12 and {k: w for k, w in shown} == want and set(want.values()) - {""}
    # the flipped filter lists exactly those, and clicking one in the list replays it
    page.check("[data-testid=filter-flipped]")
    ids = page.eval_on_selector_all("[data-testid=trial-row]", "rs => rs.map(r => r.children[1].textContent)")
    assert sorted(ids) == sorted(flipped)
    page.click(f"[data-flip='{flipped[0]}']")
    page.wait_for_function(f"document.querySelector('[data-testid=replay-title]').textContent.startsWith('{flipped[0]}')")
    page.close()
    p.check_clean()


def test_unknown_run_in_the_url_is_a_message_not_a_crash(app_url: str, browser: object) -> None:
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=no/such/run")
    page.wait_for_selector("[data-testid=message]:not([hidden])")
    assert "no run 'no/such/run'" in page.inner_text("[data-testid=message]")
    assert page.locator("[data-testid=run]").count() >= 3  # the runs list still works
    damaged = page.inner_text("[data-run=damaged]")
    assert "damaged" in damaged and "run.json" in damaged
    page.click("[data-run=damaged]")
    page.wait_for_function("document.querySelector('[data-testid=message]').textContent.includes('damaged')")
    assert "Traceback" not in page.inner_text("[data-testid=message]")
    page.click("[data-run=box]")  # and a good run still opens
    page.wait_for_selector("[data-testid=trial-row]")
    assert page.is_hidden("[data-testid=message]")
    page.close()
    assert p.outside == []
    # only the browser's own notes of the 404 (unknown run) and 400 (damaged run) answers
    assert all(re.fullmatch(r"Failed to load resource: .* status of 40[04] .*", e) for e in p.errors), p.errors


def test_compare_two_runs_side_by_side(app_url: str, browser: object) -> None:
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=box")
    page.wait_for_selector("[data-testid=trial-row]")
    page.click("[data-cmp=labelled]")
    page.wait_for_selector("[data-testid=compare]:not([hidden])")
    text = page.inner_text("[data-testid=compare]")
    assert "3 in common (9 only left, 0 only right); 2 differ" in text
    differ = page.eval_on_selector_all("[data-testid=compare-differ] tr", "rs => rs.map(r => r.dataset.cmpid)")
    server = _api(app_url, "/api/compare?a=box&b=labelled")
    assert differ == [d["id"] for d in server["differ"]]  # type: ignore[union-attr,index]
    page.click(f"[data-cmpid='{differ[0]}']")  # replays the candidate in the open run
    page.wait_for_function(f"document.querySelector('[data-testid=replay-title]').textContent.startsWith('{differ[0]}')")
    page.close()
    p.check_clean()


def test_export_a_clip_and_play_it_back(app_url: str, browser: object) -> None:
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=labelled")
    page.wait_for_selector("[data-testid=trial-row]")
    page.click("[data-testid=chip-failed]")
    page.wait_for_function("document.querySelectorAll('[data-testid=trial-row]').length === 1")
    page.select_option("[data-testid=export-preset]", "preview")
    page.click("[data-testid=export]")
    page.wait_for_selector("[data-testid=export-video]", timeout=180_000)
    page.wait_for_function("(() => { const v = document.querySelector('[data-testid=export-video]');"
                           " return v.readyState >= 2 && v.currentTime > 0.2; })()", timeout=30_000)
    w, h = page.evaluate("(() => { const v = document.querySelector('[data-testid=export-video]'); return [v.videoWidth, v.videoHeight]; })()")
    assert w >= 320 and h >= 240 and w <= 3840 and h <= 2160
    src = page.get_attribute("[data-testid=export-video]", "src")
    assert src and src.startswith("/api/jobs/") and src.endswith(".mp4")
    page.close()
    p.check_clean()


def _box_config(folder: Path, **extra: object) -> Path:
    """A `--config` for a 12-candidate run of the 4 cm box (the mesh and CoACD cache of build_runs)."""
    mesh = Path(json.loads((folder / "box" / "run.json").read_text())["object"]["path"])
    cfg = {"object": str(mesh), "gripper": "franka_hand", "max_candidates": 12, "sampler": {"num_samples": 60}, **extra}
    p = folder.parent / f"cfg_{len(extra)}_{abs(hash(json.dumps(extra, sort_keys=True))) % 10_000}.json"
    p.write_text(json.dumps(cfg))
    return p


def _cache(folder: Path) -> Path:
    return Path(json.loads((folder / "box" / "run.json").read_text())["object"]["path"]).parent / "cache"


def test_a_run_being_written_appears_and_updates_live(served: Path, app_url: str, browser: object) -> None:
    """A real `pbss run` writes into the served folder while the page is open: the run shows as
    running with growing progress, then as done with its counts, and opens by itself."""
    # 800 trials on one thread, a part every 2 candidates: several seconds even on a quiet machine,
    # so the page (polling every 2 s) sees the progress move more than once
    cfg = _box_config(served, max_candidates=160, sampler={"num_samples": 1200}, chunk_size=2,
                      trial={"batch_size": 10, "gravity": "five"})
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=live")  # asked for before it exists: a message, then it opens when done
    page.wait_for_selector("[data-testid=run]")
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    proc = subprocess.Popen([sys.executable, "-m", "pbss_engine.cli", "run", "--config", str(cfg), "--out",
                             str(served / "live"), "--workers", "1", "--cache", str(_cache(served))], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        seen: list[str] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            text = page.evaluate("(() => { const e = document.querySelector('[data-run=live]'); return e ? e.className + ' | ' + e.textContent : ''; })()")
            if text and (not seen or seen[-1] != text):
                seen.append(text)
            if "done" in text.split("|")[0]:
                break
            time.sleep(0.3)
        assert proc.wait(60) == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        if proc.poll() is None:
            proc.kill()
    running = [t for t in seen if "running" in t.split("|")[0]]
    assert running, seen
    progress = {t.split("running: ")[1].split(" candidates")[0] for t in running if "running: " in t}
    assert len(progress) >= 2, f"the progress never moved while the run was written: {seen}"
    n = json.loads((served / "live" / "run.json").read_text())["trials"]
    assert "done" in seen[-1].split("|")[0] and f"{n} trials" in seen[-1]
    page.wait_for_function(f"window.pbss.data && window.pbss.run === 'live' && window.pbss.data.trials.length === {n}",
                           timeout=20_000)
    page.close()
    assert p.outside == []
    assert all(re.fullmatch(r"Failed to load resource: .* status of 40[04] .*", e) for e in p.errors), p.errors


def test_every_gravity_direction_of_a_candidate_side_by_side(served: Path, browser: object, tmp_path: Path) -> None:
    cfg = _box_config(served, max_candidates=2, trial={"gravity": "five"})
    out = tmp_path / "rec" / "five"
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    subprocess.run([sys.executable, "-m", "pbss_engine.cli", "run", "--config", str(cfg), "--out", str(out),
                    "--cache", str(_cache(served))], env=env,
                   check=True, capture_output=True, timeout=300)
    proc, url = _start("app", str(tmp_path / "rec"), "--no-browser", "--serve-for", "120")
    try:
        p = Page(browser)
        page = p.page
        page.goto(url + "?run=five")
        page.wait_for_selector("[data-testid=trial-row]")
        assert page.locator("[data-testid=trial-row]").count() == 10
        page.check("[data-testid=all-gravity]")
        page.locator("[data-testid=trial-row]").nth(0).click()
        page.wait_for_function("window.pbss.replay && window.pbss.replay.views.length === 5", timeout=30_000)
        gravities = page.evaluate("window.pbss.replay.views.map(v => v.trial.gravity.join(','))")
        assert len(set(gravities)) == 5
        time.sleep(0.5)
        img = _canvas(page)
        h, w = img.shape[:2]
        # five viewports in a 3 x 2 grid: each of the filled cells shows geometry
        for i in range(5):
            cell = img[(i // 3) * h // 2 : (i // 3 + 1) * h // 2, (i % 3) * w // 3 : (i % 3 + 1) * w // 3]
            assert cell.std() > 10, f"viewport {i} is blank"
        page.close()
        p.check_clean()
    finally:
        _stop(proc)


def test_live_mode_runs_trials_in_the_page(served: Path, app_url: str, browser: object) -> None:
    """A candidate simulated again in real time: paused first, then resumed, moving in the 3D view,
    with step, phase and its outcome when it ends (the hand-labelled "fall" really holds)."""
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=labelled")
    page.wait_for_selector("[data-testid=trial-row]")
    page.click("[data-testid=chip-failed]")
    page.wait_for_function("document.querySelectorAll('[data-testid=trial-row]').length === 1")
    cid = page.eval_on_selector("[data-testid=trial-row]", "r => r.children[1].textContent")
    page.select_option("[data-testid=live-speed]", "0.25")
    page.click("[data-testid=live-start]")
    page.wait_for_function("window.pbss.live && window.pbss.live.state && window.pbss.live.state.frame.poses")
    st = page.evaluate("window.pbss.live.state")
    assert st["paused"] is True and st["step"] == 0 and st["candidate_id"] == cid
    still = _canvas(page)
    time.sleep(0.5)
    assert np.abs(_canvas(page) - still).mean() < 0.5, "a paused session moved"
    page.click("[data-testid=live-resume]")
    page.wait_for_function("window.pbss.live.state.step > 150", timeout=30_000)  # past the close, lifting
    a = _canvas(page)
    time.sleep(0.5)
    b = _canvas(page)
    assert np.abs(a - b).mean() > 0.2, "the live view does not move"
    assert "live ·" in page.inner_text("[data-testid=phase]")
    page.wait_for_function("(window.pbss.live.state.history || []).length >= 1", timeout=60_000)
    hist = page.evaluate("window.pbss.live.state.history")
    assert hist[0]["id"] == cid and hist[0]["outcome"] == "good"
    assert cid in page.inner_text("[data-testid=live-history]")
    page.wait_for_function("window.pbss.live.state.saved === 1")
    saved = page.evaluate("window.pbss.live.state.saving_to")
    assert saved == "labelled-live-1"
    page.click("[data-testid=live-stop]")
    # the session is saved as a normal run folder and appears in the runs list as a finished run
    page.wait_for_function("(window.pbss.runs || []).some(r => r.run === 'labelled-live-1' && r.status === 'done')",
                           timeout=30_000)
    t = _api(app_url, "/api/runs/labelled-live-1/trials")
    assert [(r["id"], r["outcome"]) for r in t["trials"]] == [(cid, "good")]  # type: ignore[union-attr,index]
    run_json = json.loads((served / "labelled-live-1" / "run.json").read_text())
    assert run_json["config"]["mode"] == "interactive" and run_json["candidates"] == 1
    assert (served / "labelled-live-1" / "grasps.xml").is_file()
    page.close()
    p.check_clean()


def test_a_validated_run_shows_the_files_labels_and_the_agreement(browser: object, tmp_path: Path,
                                                                  cache_dir: Path) -> None:
    """test_app.py's validated box run (file and PBSS disagree on v00002 and v00003): the file's
    label is a column, the agreement and its confusion table are shown and follow the sliders the
    way the server re-labels, and the chip keeps only the grasps that disagree."""
    from test_app import make_validated_run

    make_validated_run(tmp_path / "rec", cache_dir)
    proc, url = _start("app", str(tmp_path / "rec"), "--no-browser", "--serve-for", "120")
    try:
        p = Page(browser)
        page = p.page
        page.goto(url + "?run=validated")
        page.wait_for_selector("[data-testid=trial-row]")
        assert "validated acronym · agrees 50 %" in page.inner_text("[data-testid=run-validated]")
        files = page.eval_on_selector_all("[data-testid=row-file]", "rs => rs.map(r => r.textContent)")
        assert files == ["success", "success", "failure", "success"]
        assert page.inner_text("[data-testid=agreement-value]") == "50.0 %"
        cells = {f"{o}-{f}": page.inner_text(f"[data-testid=agree-{o}-{f}]")
                 for o in ("good", "fall", "bad") for f in ("success", "failure")}
        assert cells == {"good-success": "2", "good-failure": "1", "fall-success": "1", "fall-failure": "0",
                         "bad-success": "0", "bad-failure": "0"}
        # why PBSS disagrees, on the file cell of a disagreeing row
        assert "fell" in page.get_attribute("[data-testid=trial-row]:nth-child(4) [data-testid=row-file]", "title")
        page.click("[data-testid=chip-disagree]")
        page.wait_for_function("document.querySelectorAll('[data-testid=trial-row]').length === 2")
        ids = page.eval_on_selector_all("[data-testid=trial-row]", "rs => rs.map(r => r.children[1].textContent)")
        assert sorted(ids) == ["v00002", "v00003"]
        # a threshold no trial meets: the held grasps turn bad, and the agreement follows
        page.evaluate("""() => { const s = document.getElementById('s-threshold'); s.value = '1';
                                 s.dispatchEvent(new Event('input')); }""")
        page.wait_for_function("document.querySelector('[data-testid=agreement-value]').textContent === '25.0 %'")
        m = page.evaluate("window.pbss.metric")
        q = "&".join(f"{k}={m[k]!r}" for k in ("pos_th", "rot_th", "threshold", "discovered_threshold", "w_t"))
        server = _api(url, "/api/runs/validated/relabel?" + q)["agreement"]
        assert sorted(page.evaluate("[...window.pbss.agree.differ]")) == sorted(server["disagree_ids"])  # type: ignore[index]
        assert page.locator("[data-testid=trial-row]").count() == 3  # the chip follows the new labels
        page.close()
        p.check_clean()
    finally:
        _stop(proc)


def test_why_column_and_reason_filter_then_the_replay_says_why(app_url: str, browser: object) -> None:
    rows = _api(app_url, "/api/runs/labelled/trials")["trials"]
    failed = [r for r in rows if r["reason"]]  # type: ignore[union-attr,index]
    assert {r["outcome"] for r in failed} == {"fall", "discovered"}  # type: ignore[index]
    fall = next(r for r in failed if r["outcome"] == "fall")  # type: ignore[index]
    p = Page(browser)
    page = p.page
    page.goto(app_url + "?run=labelled")
    page.wait_for_selector("[data-testid=trial-row]")
    assert "why" in page.inner_text("#table-head")
    whys = page.eval_on_selector_all("[data-testid=row-why]", "es => es.map(e => e.textContent.replace(/ [✓✗]$/, ''))")
    assert sorted(whys) == sorted(r["reason"] or "" for r in rows)  # type: ignore[index]
    page.select_option("[data-testid=filter-reason]", fall["reason"])  # type: ignore[arg-type,index]
    want = sum(r["reason"] == fall["reason"] for r in rows)  # type: ignore[index]
    page.wait_for_function(f"document.querySelectorAll('[data-testid=trial-row]').length === {want}")
    page.click("[data-testid=trial-row][data-outcome=fall]")
    page.wait_for_function("window.pbss.player.firstFrameShown > 0", timeout=20_000)
    page.wait_for_function("document.querySelector('[data-testid=replay-title]').textContent.includes(' mm')")
    title = page.inner_text("[data-testid=replay-title]")
    assert fall["key"] in title and f"{fall['reason']}: moved" in title, title  # type: ignore[index]
    c = fall["finger_contacts_end"]  # type: ignore[index]
    assert f"L {c[0]} R {c[1]} palm {c[2]}" in title, title
    page.close()
    p.check_clean()


def test_extra_metrics_are_generic_columns(browser: object, tmp_path: Path, cache_dir: Path) -> None:
    """A run with an extra metric (hold_slip): one sortable column per field, headed by results.json's
    names and units, aligned with its cells, showing the API's values; the page knows no metric."""
    import trimesh

    from pbss_engine.config import load_config
    from pbss_engine.orchestration.stages import run_pipeline

    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    cfg = load_config(None, {"object": str(mesh), "max_candidates": 5, "sampler.num_samples": 40, "workers": 1,
                             "metric.extra": ["hold_slip"]})
    run_pipeline(cfg, out=tmp_path / "rec" / "slip", cache_dir=cache_dir)
    proc, url = _start("app", str(tmp_path / "rec"), "--no-browser", "--serve-for", "120")
    try:
        p = Page(browser)
        page = p.page
        page.goto(url + "?run=slip")
        page.wait_for_selector("[data-testid=trial-row]")
        heads = page.eval_on_selector_all("[data-testid=extra-head]", "hs => hs.map(h => h.textContent)")
        assert heads == ["slip_mm mm", "slip_deg deg", "slip_rate_mm_s mm/s", "grip_force_n N", "held_fraction"]
        tip = page.get_attribute("[data-testid=extra-head]", "title")
        assert tip is not None and tip.startswith("hold_slip: ") and "[mm]" in tip
        # scrolled sideways as a user reaches them, each column's header sits over its cells (the grid
        # has a track per extra field, and the header follows the table's scroll)
        page.evaluate("document.getElementById('table').scrollLeft = 100000")
        page.wait_for_function("document.getElementById('table-head').scrollLeft > 0")
        hx = page.eval_on_selector_all("[data-testid=extra-head]", "hs => hs.map(h => h.getBoundingClientRect().left)")
        cx = page.eval_on_selector_all("[data-testid=trial-row]:first-child [data-testid=row-extra]",
                                       "cs => cs.map(c => c.getBoundingClientRect().left)")
        assert len(hx) == len(cx) == 5 and max(abs(a - b) for a, b in zip(hx, cx, strict=True)) < 2, (hx, cx)
        rows = _api(url, "/api/runs/slip/trials")["trials"]
        # sort by slip_mm: the cells follow the API's values, in order, formatted as the page formats numbers
        page.click("[data-testid=extra-head] >> nth=0")
        page.wait_for_function("window.pbss.sortKey === 'x:hold_slip.slip_mm'")
        want = sorted(r["metrics"]["hold_slip"]["slip_mm"] for r in rows)  # type: ignore[index,attr-defined]
        cells = page.eval_on_selector_all("[data-testid=trial-row]",
                                          "rs => rs.map(r => r.querySelectorAll('[data-testid=row-extra]')[0].textContent)")

        def js_fmt(x: float) -> str:  # app.js fmt(x): 3 decimals, exponent below 1e-3
            if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e4):
                m, e = f"{x:.2e}".split("e")
                return f"{m}e{int(e):+d}"
            return f"{x:.3f}"

        assert cells == [js_fmt(x) for x in want] and len(cells) == 5 and all(cells)
        page.close()
        p.check_clean()
    finally:
        _stop(proc)


def test_an_early_stopped_run_says_when_its_labels_are_approximate(browser: object, tmp_path: Path,
                                                                   cache_dir: Path) -> None:
    """A run made with --early-stop: at its own thresholds the page says nothing; once a slider
    moves, it says how many trials stopped once decided and names `pbss rescore --finish`."""
    import trimesh

    from pbss_engine.config import load_config
    from pbss_engine.io.trajectories import load_trajectories
    from pbss_engine.orchestration.stages import run_pipeline

    obj = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.05, 0.06)).export(obj)
    cfg = load_config(None, {"object": str(obj), "max_candidates": 8, "workers": 2, "early_stop": True})
    run_pipeline(cfg, out=tmp_path / "rec" / "early", cache_dir=cache_dir)
    trajs = load_trajectories(tmp_path / "rec" / "early" / "trajectories.npz", with_qpos=False)
    stopped = sum(not t.fell and t.steps < cfg.trial.nstep for t in trajs)
    assert stopped > 0
    proc, url = _start("app", str(tmp_path / "rec"), "--no-browser", "--serve-for", "120")
    try:
        p = Page(browser)
        page = p.page
        page.goto(url + "?run=early")
        page.wait_for_selector("[data-testid=trial-row]")
        assert page.locator("[data-testid=early-stop-note]").count() == 0
        page.evaluate("""() => { const s = document.getElementById('s-threshold'); s.value = '0.99';
                                 s.dispatchEvent(new Event('input')); }""")
        page.wait_for_selector("[data-testid=early-stop-note]")
        note = page.inner_text("[data-testid=early-stop-note]")
        assert note.startswith(f"{stopped} trials of this run stopped once decided") and "pbss rescore RUN --finish" in note
        page.click("#reset-metric")
        page.wait_for_function("document.querySelectorAll('[data-testid=early-stop-note]').length === 0")
        page.close()
        p.check_clean()
    finally:
        _stop(proc)
