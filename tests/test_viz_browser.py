"""A real headless Chromium (Debian's, driven by Playwright) opens `pbss view` and the interactive page.

The servers run as `pbss` child processes bound to 127.0.0.1 on free ports and are killed at the
end. A page counts as showing the scene when its 3D area is neither blank nor a loading screen:
many distinct colours and real contrast. WebGPU stays off (rerun falls back to WebGL).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from test_viz_logging import build_runs

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,  # headless Chromium on a real recording: ~50 s
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian chromium at /usr/bin/chromium"),
]
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_runs(tmp_path_factory.mktemp("viz"))


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def _new_page(browser: object) -> object:
    """A page that reaches only 127.0.0.1 (the rerun viewer asks for a web font; it fails at once)."""
    page = browser.new_page(viewport={"width": 1280, "height": 800})  # type: ignore[attr-defined]
    page.route("**/*", lambda r: r.continue_() if "//127.0.0.1" in r.request.url else r.abort())
    return page


def _start(*args: str) -> tuple[subprocess.Popen[str], str]:
    """Start `pbss ARGS` and return it with the first http://127.0.0.1 URL it prints."""
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL") or "egl")
    proc = subprocess.Popen([sys.executable, "-m", "pbss_engine.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
    deadline = time.monotonic() + 60
    lines = []
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        lines.append(line)
        m = re.search(r"(http://127\.0\.0\.1:\d+/\S*)", line)
        if m:
            return proc, m.group(1)
    _stop(proc)
    pytest.fail("no URL printed:\n" + "".join(lines))


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _shows_scene(png: bytes, box: tuple[float, float, float, float]) -> tuple[bool, float, int]:
    import io

    import imageio.v2 as imageio

    img = np.asarray(imageio.imread(io.BytesIO(png)))[..., :3]
    h, w = img.shape[:2]
    x0, y0, x1, y1 = box
    crop = img[int(y0 * h) : int(y1 * h), int(x0 * w) : int(x1 * w)]
    buckets, counts = np.unique(crop.reshape(-1, 3) // 8, axis=0, return_counts=True)
    std = float(crop.std())
    # a loading or blank page is one flat colour; the scene has shaded geometry on a background
    return std > 12 and len(buckets) >= 12 and counts.max() < 0.9 * counts.sum(), std, len(buckets)


def _wait_for_scene(page: object, box: tuple[float, float, float, float], out: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    last = (False, 0.0, 0)
    while time.monotonic() < deadline:
        time.sleep(1.0)
        png = page.screenshot(timeout=60_000)  # type: ignore[attr-defined]
        last = _shows_scene(png, box)
        if last[0]:
            out.write_bytes(png)
            return
    out.write_bytes(png)
    pytest.fail(f"the page never showed the scene (std {last[1]:.1f}, {last[2]} colours): {out}")


def test_pbss_view_shows_the_recording(runs: dict[str, Path], browser: object, tmp_path: Path) -> None:
    proc, url = _start("view", str(runs["run"]), "--no-browser", "--serve-for", "120")
    try:
        assert url.startswith("http://127.0.0.1:") and "127.0.0.1%3A" in url  # the viewer and its data stream
        page = _new_page(browser)
        page.goto(url + "&renderer=webgl")  # type: ignore[attr-defined]
        _wait_for_scene(page, (0.17, 0.08, 0.52, 0.62), tmp_path / "view.png", timeout=60)
        page.close()
        assert (runs["run"] / "viz" / "run.rrd").exists()
    finally:
        _stop(proc)
    port = url.split(":")[2].split("/")[0]
    left = subprocess.run(["pgrep", "-f", f"web-viewer-port {port}"], check=False, capture_output=True, text=True)
    assert left.stdout.strip() == "", "the viewer server outlived `pbss view`"


def test_interactive_page_shows_the_scene_and_obeys(runs: dict[str, Path], browser: object, tmp_path: Path) -> None:
    from pbss_engine.orchestration.run_folder import load_run

    ids = [c.id for c in load_run(runs["run"]).candidates[:3]]
    proc, url = _start("interactive", str(runs["run"]), "--no-browser", "--start-paused", "--candidates",
                       ",".join(ids))
    try:
        def api(path: str, body: dict[str, object] | None = None) -> dict[str, object]:
            req = urllib.request.Request(url + path.lstrip("/"), data=None if body is None else json.dumps(body).encode(),
                                         method="GET" if body is None else "POST")
            with urllib.request.urlopen(req, timeout=5) as r:
                return json.loads(r.read())  # type: ignore[no-any-return]

        page = _new_page(browser)
        page.goto(url)  # type: ignore[attr-defined]
        _wait_for_scene(page, (0.05, 0.1, 0.75, 0.9), tmp_path / "interactive.png", timeout=30)
        s = api("/api/state")
        assert s["paused"] is True and s["candidate_id"] == ids[0] and s["step"] == 0
        api("/api/control", {"action": "step", "steps": 40})
        time.sleep(1.0)
        assert api("/api/state")["step"] == 40
        page.click("#skip")  # the page's own button
        deadline = time.monotonic() + 10
        while api("/api/state")["candidate_id"] != ids[1] and time.monotonic() < deadline:
            time.sleep(0.2)
        assert api("/api/state")["candidate_id"] == ids[1]
        api("/api/control", {"action": "jump", "id": ids[2]})
        api("/api/control", {"action": "speed", "speed": 20})
        api("/api/control", {"action": "resume"})
        deadline = time.monotonic() + 20
        while not api("/api/state").get("done") and time.monotonic() < deadline:
            time.sleep(0.2)
        hist = api("/api/state")["history"]
        assert [(h["id"], h["outcome"]) for h in hist][:2] == [(ids[0], "skipped"), (ids[1], "skipped")]  # type: ignore[index]
        assert hist[2]["id"] == ids[2] and hist[2]["outcome"] == "good"  # type: ignore[index]
        badge = page.eval_on_selector("#badge", "e => getComputedStyle(e).backgroundColor")
        assert badge in ("rgb(40, 200, 60)",) or api("/api/state")["color"] == "#28c83c"
        page.close()
        api("/api/control", {"action": "quit"})
        assert proc.wait(15) == 0
    finally:
        _stop(proc)
