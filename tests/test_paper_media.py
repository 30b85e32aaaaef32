"""pbss_viz.paper_media: publishable clips and stills (one cell per candidate, pages capped at 4K).

Tiny frames and coarse checks (frame sizes, file and page counts, cell colours, the clip decodes
and plays back), never golden images. Rendering is offscreen (MUJOCO_GL=egl, set in conftest).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_viz_logging import build_runs

from pbss_engine.errors import InputError
from pbss_viz.palette import DISCOVERED, FAILED, GOOD

TINY = dict(cell_width=64, cell_height=48, max_width=128, max_height=96, fps=10.0, hold=0.2, x264_preset="veryfast")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_runs(tmp_path_factory.mktemp("media"))


@pytest.fixture(scope="module")
def gravity_run(runs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 candidates of the box, each under five gravity directions (15 trials)."""
    from pbss_engine.config import load_config
    from pbss_engine.orchestration.stages import run_pipeline

    base = runs["run"].parent
    cfg = load_config(None, {"object": str(base / "box.obj"), "gripper": "franka_hand", "max_candidates": 3,
                             "sampler.num_samples": 60, "trial.gravity": "five"})
    out = tmp_path_factory.mktemp("gravity") / "run"
    run_pipeline(cfg, out=out, cache_dir=base / "cache")
    return out


def _frames(path: Path) -> list[np.ndarray]:
    import imageio.v2 as imageio

    with imageio.get_reader(str(path), format="FFMPEG") as r:
        return [np.asarray(f) for f in r]


def _border(cell: np.ndarray, px: int = 2) -> np.ndarray:
    """The median colour of a cell's outer pixels (bottom edge and the sides' middle thirds)."""
    h, w = cell.shape[:2]
    strips = [cell[h - px :, w // 4 : 3 * w // 4], cell[h // 3 : 2 * h // 3, :px], cell[h // 3 : 2 * h // 3, w - px :]]
    return np.median(np.concatenate([s.reshape(-1, 3) for s in strips]), axis=0)


def _close(rgb: np.ndarray, want: tuple[int, int, int], tol: float = 45) -> bool:
    return bool(np.abs(rgb - np.asarray(want, float)).max() < tol)


# -- pure parts -------------------------------------------------------------------------------


def test_short_ids_are_unique_prefixes() -> None:
    from pbss_viz.paper_media import short_ids

    ids = ["o1a2b3c4d5", "o1a2b9c4d5", "i77777777a", "o1a2b3c4d6", "off0000000"]
    s = short_ids(ids)
    assert len(set(s.values())) == len(ids)
    for full, short in s.items():
        assert full.startswith(short) and len(short) >= 5
        assert [i for i in ids if i.startswith(short)] == [full]
    assert s["off0000000"] == "off00" and s["o1a2b3c4d5"] == "o1a2b3c4d5"


def test_layouts_never_exceed_4k_and_page_every_selection() -> None:
    from pbss_viz.paper_media import MAX_FRAME, PRESETS, MediaPreset, pages, plan_layout

    for p in PRESETS.values():
        for n in (1, 2, 3, 5, 7, 12, 13, 24, 25, 100, 1000):
            lay = plan_layout(n, p)
            assert lay.width <= min(p.max_width, MAX_FRAME[0]) and lay.height <= min(p.max_height, MAX_FRAME[1])
            assert lay.width % 2 == 0 and lay.height % 2 == 0
            got = pages(list(range(n)), lay)  # type: ignore[arg-type]
            assert len(got) == math.ceil(n / lay.per_page) and sum(len(g) for g in got) == n
            if n <= lay.per_page:
                assert lay.per_page - n < lay.cols or lay.rows == 1, (p.name, n, lay)  # no empty row
    paper = PRESETS["paper"]
    assert plan_layout(100, paper).per_page == 24 and len(pages(list(range(100)), plan_layout(100, paper))) == 5
    with pytest.raises(InputError, match="must fit within 3840x2160"):
        MediaPreset("huge", cell_width=640, cell_height=480, max_width=7680)
    with pytest.raises(InputError, match="unknown media preset 'poster': choose one of paper"):
        from pbss_viz.paper_media import get_preset

        get_preset("poster")


def test_qpos_between_saved_frames_is_interpolated(runs: dict[str, Path]) -> None:
    from pbss_viz.paper_media import _quat_slices, qpos_at
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["run"])
    t = replay.trials[0]
    quats = _quat_slices(replay.scene.model)
    qt = t.trajectory.qpos_times
    assert np.allclose(qpos_at(t, float(qt[3]), quats), t.trajectory.qpos[3])
    mid = qpos_at(t, float(qt[3] + qt[4]) / 2, quats)
    lo, hi = np.minimum(t.trajectory.qpos[3], t.trajectory.qpos[4]), np.maximum(t.trajectory.qpos[3], t.trajectory.qpos[4])
    assert np.all(mid >= lo - 1e-6) and np.all(mid <= hi + 1e-6)
    for s in quats:
        assert abs(float(np.linalg.norm(mid[s])) - 1.0) < 1e-9
    assert np.allclose(qpos_at(t, 99.0, quats), t.trajectory.qpos[-1])


# -- rendering --------------------------------------------------------------------------------


def test_one_cell_per_candidate_worst_gravity(gravity_run: Path, tmp_path: Path) -> None:
    from pbss_viz.paper_media import MediaPreset, candidate_cells, render_pages
    from pbss_viz.replay import load_replay

    replay = load_replay(gravity_run)
    assert len(replay.trials) == 15
    cells = candidate_cells(replay, None)
    assert [c.candidate.id for c in cells] == [r.candidate_id for r in replay.results]
    assert [c.trajectory.gravity_id for c in cells] == [r.worst for r in replay.results]
    # an id shows the worst direction, a key its own; repeats of a candidate are dropped
    r0 = replay.results[0]
    other = (r0.worst + 1) % 5
    picked = candidate_cells(replay, [f"{r0.candidate_id}/g{other}", r0.candidate_id, replay.results[1].candidate_id])
    assert [c.key for c in picked] == [f"{r0.candidate_id}/g{other}", f"{replay.results[1].candidate_id}/g"
                                       f"{replay.results[1].worst}"]
    files = render_pages(replay, cells, tmp_path, name="g", kind="still", preset=MediaPreset("tiny", **TINY))
    assert [f.name for f in files] == ["g.png"]
    import imageio.v2 as imageio

    img = imageio.imread(files[0])
    assert img.shape == (96, 128, 3)  # 3 cells (not 15) in a 2 x 2 grid


def test_clip_pages_decode_with_outcome_colours(runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_viz.paper_media import MediaPreset, candidate_cells, clip_frames, render_pages
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["run"])  # 12 candidates, all good
    tiny = MediaPreset("tiny", **TINY)
    cells = candidate_cells(replay, None)
    seen: list[tuple[int, int]] = []
    files = render_pages(replay, cells, tmp_path, name="all", preset=tiny, slow_motion=2.0,
                         progress=lambda d, t: seen.append((d, t)))
    assert [f.name for f in files] == ["all-p01.mp4", "all-p02.mp4", "all-p03.mp4"]  # 12 cells, 4 a page
    total = seen[-1][1]
    assert seen[0] == (0, total) and seen[-1] == (total, total)
    assert [d for d, _ in seen] == list(range(total + 1))
    want = clip_frames(cells[:4], tiny, 2.0)
    assert want > 2 * 10 * float(cells[0].trajectory.qpos_times[-1])  # slowed down twice
    import imageio.v2 as imageio

    for f in files:
        with imageio.get_reader(str(f), format="FFMPEG") as rd:
            meta = rd.get_meta_data()
        assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
        frames = _frames(f)
        assert len(frames) == want
        assert frames[0].shape == (96, 128, 3)
        for cell in (frames[-1][:48, :64], frames[-1][48:, 64:]):
            assert _close(_border(cell), GOOD), _border(cell)
        assert float(np.abs(frames[0].astype(float) - frames[len(frames) // 2]).mean()) > 0.5  # it moves


def test_export_media_still_and_clip(runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_viz.paper_media import export_media
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["labelled"])  # good, fall, discovered
    ids = [t.candidate.id for t in replay.trials]
    files = export_media(runs["labelled"], ids, tmp_path, kind="still", preset="preview")
    assert [f.name for f in files] == ["labelled-preview.png"]
    import imageio.v2 as imageio

    img = imageio.imread(files[0])
    assert img.shape == (480, 640, 3)  # 2 x 2 cells of 320 x 240
    cells = [img[:240, :320], img[:240, 320:], img[240:, :320]]
    assert [_close(_border(c), w) for c, w in zip(cells, (GOOD, FAILED, DISCOVERED), strict=True)] == [True] * 3
    assert (img[240:, 320:] == 255).all()  # the empty cell
    inner = cells[0][30:-10, 10:-10].astype(float)
    assert inner.std() > 5  # a scene, not a flat frame
    clip = export_media(runs["labelled"], ids[:1], tmp_path, preset="preview", name="one")
    assert [f.name for f in clip] == ["one.mp4"]
    frames = _frames(clip[0])
    assert frames[0].shape == (240, 320, 3) and len(frames) > 10


def test_export_media_bad_input(runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_viz.paper_media import export_media

    with pytest.raises(InputError, match="no candidate or trial 'nope'"):
        export_media(runs["run"], ["nope"], tmp_path)
    with pytest.raises(InputError, match="unknown media preset"):
        export_media(runs["run"], None, tmp_path, preset="poster")
    with pytest.raises(InputError, match="slow motion must lie in"):
        export_media(runs["run"], None, tmp_path, slow_motion=0.0)
    with pytest.raises(InputError, match="unknown media kind"):
        export_media(runs["run"], None, tmp_path, kind="gif")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="not a finished PBSS run"):
        export_media(tmp_path, None, tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_export_media_renders_in_a_child_without_offscreen_gl(runs: dict[str, Path], tmp_path: Path) -> None:
    """A process whose mujoco came up without an offscreen backend still exports (in a child)."""
    import os
    import subprocess
    import sys

    code = ("import sys, json; from pathlib import Path\n"
            "import mujoco\n"
            "from pbss_viz.render import offscreen_ready\n"
            "assert not offscreen_ready(), 'this check needs a process without offscreen GL'\n"
            "from pbss_viz.paper_media import export_media\n"
            "seen = []\n"
            f"files = export_media(Path({str(runs['labelled'])!r}), None, Path({str(tmp_path)!r}), kind='still',"
            " preset='preview', progress=lambda d, t: seen.append((d, t)))\n"
            "print(json.dumps({'files': [str(f) for f in files], 'seen': seen}))\n"
            "try:\n"
            f"    export_media(Path({str(runs['labelled'])!r}), ['nope'], Path({str(tmp_path)!r}))\n"
            "except Exception as e:\n"
            "    print(type(e).__name__, e)\n")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env["MUJOCO_GL"] = "disable"  # mujoco imports, with no GL at all
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    import json

    out = json.loads(r.stdout.splitlines()[0])
    assert [Path(f).name for f in out["files"]] == ["labelled-preview.png"]
    assert out["seen"][0] == [0, 3] and out["seen"][-1] == [3, 3]
    assert r.stdout.splitlines()[1].startswith("InputError no candidate or trial 'nope'")


# -- pbss video ---------------------------------------------------------------------------------


def test_capped_grid_turns_the_102_trial_montage_into_4k_pages() -> None:
    from pbss_viz.render import MAX_FRAME, capped_grid, page_paths

    cols, per_page = capped_grid(102, 3, 640, 480)  # `pbss video --trials failed --grid 3` on 102 trials
    assert (cols, per_page) == (3, 12) and math.ceil(102 / per_page) == 9
    assert cols * 640 <= MAX_FRAME[0] and per_page // cols * 480 <= MAX_FRAME[1]
    assert capped_grid(5, 20, 640, 480) == (5, 20)  # no wider than the trials
    assert capped_grid(100, 20, 640, 480) == (6, 24)  # no wider than 4K
    assert page_paths("a/x.mp4", 1) == [Path("a/x.mp4")]
    assert page_paths("a/x.mp4", 2) == [Path("a/x-p01.mp4"), Path("a/x-p02.mp4")]


def test_video_grid_pages_instead_of_a_giant_frame(runs: dict[str, Path], tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from pbss_engine.cli import main
    from pbss_viz import render

    monkeypatch.setattr(render, "MAX_FRAME", (192, 96))  # 3 x 2 cells of 64 x 48 a page
    out = tmp_path / "grid.mp4"
    assert main(["video", str(runs["run"]), "--grid", "4", "--width", "64", "--height", "48", "--fps", "5",
                 "--out", str(out)]) == 0
    pages = sorted(tmp_path.glob("*.mp4"))
    assert [p.name for p in pages] == ["grid-p01.mp4", "grid-p02.mp4"]  # 12 trials, 6 a page
    for p in pages:
        f = _frames(p)
        assert f[0].shape == (96, 192, 3) and _close(_border(f[-1][:48, :64]), GOOD)
    assert capsys.readouterr().out.count("6 trial(s)") == 2


def test_video_preset_from_the_command_line(runs: dict[str, Path], tmp_path: Path) -> None:
    import imageio.v2 as imageio

    from pbss_engine.cli import main
    from pbss_viz.replay import load_replay

    ids = {t.outcome.value: t.candidate.id for t in load_replay(runs["labelled"]).trials}
    assert main(["video", str(runs["labelled"]), "--trials", f"{ids['fall']},{ids['discovered']}", "--preset", "preview",
                 "--out", str(tmp_path / "clips"), "--slow-motion", "1.5"]) == 0
    (clip,) = (tmp_path / "clips").iterdir()
    assert clip.name == "trials-preview.mp4"
    f = _frames(clip)
    assert f[0].shape == (240, 640, 3)  # two cells side by side
    assert _close(_border(f[-1][:, :320]), FAILED) and _close(_border(f[-1][:, 320:]), DISCOVERED)
    assert main(["video", str(runs["labelled"]), "--preset", "paper", "--png", str(tmp_path / "fig.png")]) == 0
    assert imageio.imread(tmp_path / "fig.png").shape == (960, 1280, 3)


def test_video_preset_bad_input(runs: dict[str, Path]) -> None:
    from test_viz_render import pbss

    r = pbss("video", str(runs["labelled"]), "--preset", "poster")
    assert r.returncode == 2 and "unknown media preset 'poster': choose one of paper, slides, preview" in r.stderr
    assert "Traceback" not in r.stderr
    r = pbss("video", str(runs["labelled"]), "--preset", "paper", "--grid", "3")
    assert r.returncode == 2 and "--preset lays out its own grid" in r.stderr
    r = pbss("video", str(runs["labelled"]), "--slow-motion", "0")
    assert r.returncode == 2 and "--slow-motion must lie in" in r.stderr


# -- framing ----------------------------------------------------------------------------------


def test_fit_camera_puts_every_point_inside_the_window_and_fills_it() -> None:
    from pbss_viz.paper_media import fit_camera

    rng = np.random.default_rng(3)
    window = (-0.9, 0.95, -0.95, 0.7)
    for _ in range(5):
        pts = rng.normal(size=(40, 3)) * rng.uniform(0.02, 0.2, size=3) + rng.normal(size=3)
        cam = fit_camera(pts, azimuth=135.0, elevation=-18.0, fovy=45.0, aspect=4 / 3, margin=1.1, window=window)
        az, el = np.radians(cam.azimuth), np.radians(cam.elevation)
        fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        right = np.array([np.sin(az), -np.cos(az), 0.0])
        up = np.cross(right, fwd)
        rel = pts - (np.asarray(cam.lookat) - cam.distance * fwd)
        z = rel @ fwd
        tan = np.tan(np.radians(22.5))
        x, y = rel @ right / (z * tan * 4 / 3), rel @ up / (z * tan)
        assert (z > 0).all()
        assert x.min() >= window[0] - 1e-6 and x.max() <= window[1] + 1e-6
        assert y.min() >= window[2] - 1e-6 and y.max() <= window[3] + 1e-6
        fill = max((x.max() - x.min()) / (window[1] - window[0]), (y.max() - y.min()) / (window[3] - window[2]))
        assert fill == pytest.approx(1 / 1.1, abs=1e-3)  # as tight as the margin allows
        assert (x.max() + x.min()) / 2 == pytest.approx(sum(window[:2]) / 2, abs=1e-3)


def test_cells_show_the_gripper_whole(runs: dict[str, Path]) -> None:
    """Segmentation render of each cell: the palm and the object are seen, and no gripper or object
    geom touches the edge of the part of the cell that border and banner leave free."""
    from pbss_viz.paper_media import (
        MediaPreset,
        _framed_geoms,
        _PageRenderer,
        candidate_cells,
        free_window,
        qpos_at,
    )
    from pbss_viz.replay import load_replay

    replay = load_replay(runs["labelled"])
    preset = MediaPreset("seg", cell_width=160, cell_height=120, max_width=640, max_height=480)
    cells = candidate_cells(replay, None)
    for still in (True, False):
        pr = _PageRenderer(replay, cells, preset, still=still)
        try:
            grip, objs = _framed_geoms(pr.r.model)
            wanted = set(grip.tolist()) | set(objs.tolist())
            palm = int(grip[np.argmax(pr.r.model.geom_rbound[grip])])  # the largest link (fingers may hide pads)
            seen = {palm, *objs.tolist()}
            left, right, bottom, top = free_window(preset)
            w, h = preset.cell_width, preset.cell_height
            x0, x1 = round((left + 1) / 2 * w), round((right + 1) / 2 * w) - 1
            y0, y1 = round((1 - top) / 2 * h), round((1 - bottom) / 2 * h) - 1
            pr.r.renderer.enable_segmentation_rendering()
            for t in cells:
                pr.r.camera = pr.camera(t)
                times = [None] if still else [0.0, float(t.trajectory.qpos_times[-1]) / 2, None]
                for at in times:
                    q = qpos_at(t, float(t.trajectory.qpos_times[-1]) if at is None else at, pr.quats)
                    seg = pr.r.raw(q)[..., 0].astype(int)  # geom id per pixel (-1: background)
                    assert seen <= set(np.unique(seg).tolist()), (t.key, at)
                    ring = np.concatenate([seg[y0, x0:x1], seg[y1, x0:x1], seg[y0:y1, x0], seg[y0:y1, x1]])
                    assert not (set(ring.tolist()) & wanted), (t.key, at, still)
        finally:
            pr.close()
