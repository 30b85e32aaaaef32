"""Publishable clips and stills of a run's trials: ``pbss video --preset`` and the app's export.

What a preset makes (:data:`PRESETS`; ``paper`` is the default):

- **one cell per candidate**, not per gravity repeat: a candidate shows its worst gravity direction,
  the one that decides its outcome (a trial key ``<id>/g<k>`` picks another direction);
- **a capped grid**: a frame is at most :data:`MAX_FRAME` (3840 × 2160, 4K UHD) and the preset's own
  page size; a selection that does not fit becomes pages, one file each (``<name>-p01.mp4``, …),
  all of the same frame size;
- **readable labels**: the shortest prefix of the candidate id that is unique in the run (at least
  five characters, what ``pbss video --trials`` and the app accept), the outcome and the score, on
  a banner in the outcome colour, scaled with the cell;
- **tight framing with the gripper whole**: each cell's free camera is aimed at the box around every
  gripper link and the object over its trial (the whole trial for a clip, so the camera stays put
  while the gripper lifts; the state shown for a still), measured from the saved states; all cells
  share one distance, the nearest at which the largest box fits its cell with a small margin, so
  every cell has the same scale;
- **a floor**: a chequered plane 2 cm under the lowest point of gripper and object at the start of
  the trials (visual only, no shadows), so a lifted object is seen off the ground;
- **optional slow motion**: ``slow_motion`` = 4 plays a second of simulation in four; frames between
  saved states are interpolated (positions linearly, free-joint quaternions normalised-linearly), so
  slow motion stays smooth rather than repeating frames.

Memory is bounded whatever the selection: pages are rendered one after another into one page
buffer that is streamed to the H.264 encoder frame by frame (no frame list), and a cell whose trial
has ended is not rendered again. Peak memory is the run's saved trajectories plus one page and the
encoder's look-ahead (measured in ``benchmarks/bench_media.py``).

Rendering is offscreen from saved states (:mod:`pbss_viz.render`; ``MUJOCO_GL=egl`` or ``osmesa``),
encoded as H.264 yuv420p with ``+faststart`` through imageio-ffmpeg, so browsers and players open it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from pbss_engine.errors import InputError, PbssError
from pbss_engine.metric import MetricConfig
from pbss_viz.geometry import VISUAL_GROUPS, viewed_bodies
from pbss_viz.palette import outcome_rgb
from pbss_viz.render import (
    FLOOR_GEOM,
    GL_HELP,
    RenderConfig,
    TrialRenderer,
    VideoWriter,
    offscreen_ready,
    write_png,
)
from pbss_viz.replay import RunReplay, TrialView, load_replay

MAX_FRAME = (3840, 2160)  # px: no clip or still is ever larger (4K UHD; players refuse much larger frames)
MIN_SHORT_ID = 5  # characters of a short candidate id (mode letter + 4 hex digits at least)
FLOOR_GAP = 0.02  # m: the floor lies this far under the lowest point of the gripper and object at the start
OBJECT_REACH = 0.3  # m: object states farther than this from g_ref (an unstable trial's blow-up) are not framed

Kind = Literal["clip", "still"]
KINDS: tuple[Kind, ...] = ("clip", "still")


@dataclass(frozen=True)
class MediaPreset:
    """Frame sizes [px], pacing and look of an export. See :data:`PRESETS`."""

    name: str
    cell_width: int = 640  # px, one candidate's cell
    cell_height: int = 480
    max_width: int = MAX_FRAME[0]  # px, the largest frame (a page); capped at MAX_FRAME
    max_height: int = MAX_FRAME[1]
    fps: float = 30.0  # video frames per second
    hold: float = 1.0  # s the last frame of a clip stays
    azimuth: float = 135.0  # deg, camera heading (MuJoCo convention; 135 = the scene's "front" camera)
    elevation: float = -18.0  # deg, camera pitch (negative looks down)
    margin: float = 1.12  # framing margin: 1.0 = gripper and object touch the free part of the cell
    floor: bool = True
    labels: bool = True
    border: float = 0.02  # outcome-coloured border, fraction of the cell's shorter side
    crf: int = 18  # x264 constant rate factor (lower = better quality, larger file)
    x264_preset: str = "fast"
    # the encoder's memory: frames it looks ahead and threads (each holds frames in flight); at
    # 3840x1440 the x264 defaults held ~950 MiB on 2 cores, these ~520 MiB, and stay put on more cores
    x264_lookahead: int = 10
    encoder_threads: int = 2

    def __post_init__(self) -> None:
        w, h = self.cell_width, self.cell_height
        if w < 16 or h < 16 or w % 2 or h % 2:
            raise InputError(f"preset '{self.name}': cells must be even and at least 16x16 px, got {w}x{h}")
        if not (w <= self.max_width <= MAX_FRAME[0] and h <= self.max_height <= MAX_FRAME[1]):
            raise InputError(f"preset '{self.name}': a {w}x{h} cell and a {self.max_width}x{self.max_height} page "
                             f"must fit within {MAX_FRAME[0]}x{MAX_FRAME[1]} px")
        if not self.fps > 0 or self.hold < 0 or not self.margin >= 1.0:
            raise InputError(f"preset '{self.name}': fps must be > 0, hold >= 0 and margin >= 1")


PRESETS: dict[str, MediaPreset] = {
    # figures and supplementary videos: 640x480 cells, 6 x 4 per 3840x1920 page
    "paper": MediaPreset("paper"),
    # a talk: 480x360 cells, 4 x 3 per 1920x1080 slide
    "slides": MediaPreset("slides", cell_width=480, cell_height=360, max_width=1920, max_height=1080),
    # a quick look (the app's preview): 320x240 cells, 4 x 3 per 1280x720 page, 20 fps
    "preview": MediaPreset("preview", cell_width=320, cell_height=240, max_width=1280, max_height=720, fps=20.0,
                           hold=0.5, crf=23, x264_preset="veryfast"),
}


def get_preset(name: str) -> MediaPreset:
    """The preset called ``name``; an unknown name lists the valid ones."""
    if name not in PRESETS:
        raise InputError(f"unknown media preset '{name}': choose one of {', '.join(PRESETS)}")
    return PRESETS[name]


# -- selection and labels -----------------------------------------------------------------------


def short_ids(ids: Sequence[str], *, min_len: int = MIN_SHORT_ID) -> dict[str, str]:
    """Each id's shortest prefix (at least ``min_len`` characters) that no other id of ``ids`` shares."""
    order = sorted(set(ids))
    out: dict[str, str] = {}
    for i, s in enumerate(order):
        need = min_len
        for j in (i - 1, i + 1):
            if 0 <= j < len(order):
                o = order[j]
                common = next((k for k, (a, b) in enumerate(zip(s, o, strict=False)) if a != b), min(len(s), len(o)))
                need = max(need, common + 1)
        out[s] = s[: min(need, len(s))]
    return out


def candidate_cells(replay: RunReplay, candidate_ids: Sequence[str] | None) -> list[TrialView]:
    """One trial per candidate, in the order given (None: every candidate of the run, in run order).

    A candidate id shows the candidate's worst gravity direction (the one that decides its outcome);
    a trial key ``<id>/g<k>`` shows that direction. Repeats are dropped; an unknown id raises
    :class:`InputError`."""
    by_key = {t.key: t for t in replay.trials}
    worst = {r.candidate_id: f"{r.candidate_id}/g{r.worst}" for r in replay.results}
    if candidate_ids is None:
        keys = [worst[r.candidate_id] for r in replay.results]
    else:
        keys = []
        for raw in candidate_ids:
            s = str(raw).strip()
            key = worst.get(s, s)
            if key not in by_key:
                sample = ", ".join(list(worst)[:3]) or "none"
                raise InputError(f"no candidate or trial '{s}' in run '{replay.folder}': give ids such as {sample}")
            keys.append(key)
    seen: set[str] = set()
    cells = []
    for k in keys:
        cid = k.split("/", 1)[0]
        if cid in seen or k not in by_key:
            continue
        seen.add(cid)
        cells.append(by_key[k])
    if not cells:
        raise InputError(f"nothing to render: no trials selected in run '{replay.folder}'")
    return cells


# -- layout -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """A page: ``cols`` × ``rows`` cells of ``cell_width`` × ``cell_height`` px."""

    cols: int
    rows: int
    cell_width: int
    cell_height: int

    @property
    def width(self) -> int:
        return self.cols * self.cell_width

    @property
    def height(self) -> int:
        return self.rows * self.cell_height

    @property
    def per_page(self) -> int:
        return self.cols * self.rows


def plan_layout(n: int, preset: MediaPreset) -> Layout:
    """The grid for ``n`` cells: the preset's full page when they fill one or more pages, else the
    grid with the fewest empty cells and a frame closest to 16:9."""
    cw, ch = preset.cell_width, preset.cell_height
    max_cols = max(1, min(preset.max_width, MAX_FRAME[0]) // cw)
    max_rows = max(1, min(preset.max_height, MAX_FRAME[1]) // ch)
    if n >= max_cols * max_rows:
        return Layout(max_cols, max_rows, cw, ch)
    best: tuple[float, int, int] | None = None
    for cols in range(1, max_cols + 1):
        rows = math.ceil(n / cols)
        if rows > max_rows:
            continue
        aspect = cols * cw / (rows * ch)
        cost = (cols * rows - n) + 2.0 * abs(math.log(aspect / (16 / 9)))
        if best is None or cost < best[0]:
            best = (cost, cols, rows)
    assert best is not None
    return Layout(best[1], best[2], cw, ch)


def pages(cells: Sequence[TrialView], layout: Layout) -> list[list[TrialView]]:
    return [list(cells[i : i + layout.per_page]) for i in range(0, len(cells), layout.per_page)]


# -- states between saved frames ----------------------------------------------------------------


def _quat_slices(model: mujoco.MjModel) -> list[slice]:
    out = []
    for j in range(model.njnt):
        adr = int(model.jnt_qposadr[j])
        t = int(model.jnt_type[j])
        if t == mujoco.mjtJoint.mjJNT_FREE:
            out.append(slice(adr + 3, adr + 7))
        elif t == mujoco.mjtJoint.mjJNT_BALL:
            out.append(slice(adr, adr + 4))
    return out


def qpos_at(trial: TrialView, t: float, quats: Sequence[slice]) -> np.ndarray:
    """(nq,) the trial's state at sim time ``t`` [s], interpolated between saved frames (clamped to
    the first and last); quaternions (``quats``: their qpos slices) normalised-linearly."""
    qt = np.asarray(trial.trajectory.qpos_times, float)
    q = trial.trajectory.qpos
    if t <= qt[0] or len(qt) == 1:
        return np.array(q[0], float)
    if t >= qt[-1]:
        return np.array(q[-1], float)
    k = int(np.searchsorted(qt, t, side="right"))
    a = (t - qt[k - 1]) / max(1e-12, qt[k] - qt[k - 1])
    q0, q1 = np.asarray(q[k - 1], float), np.asarray(q[k], float)
    out = q0 + a * (q1 - q0)
    for s in quats:
        b = q1[s] if float(np.dot(q0[s], q1[s])) >= 0 else -q1[s]
        v = q0[s] + a * (b - q0[s])
        out[s] = v / max(1e-12, float(np.linalg.norm(v)))
    return out


# -- framing ------------------------------------------------------------------------------------

_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)


def _framed_geoms(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(gripper geoms, object geoms) drawn in a picture: visual groups of the viewed bodies."""
    bodies = set(viewed_bodies(model))
    obj = model.body("object").id
    grip: list[int] = []
    objs: list[int] = []
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        if b in bodies and int(model.geom_group[g]) in VISUAL_GROUPS:
            (objs if b == obj else grip).append(g)
    return np.array(grip, int), np.array(objs, int)


def _corners(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> np.ndarray:
    """(8 · len(geoms), 3) world corners of the geoms' bounding boxes."""
    if len(geoms) == 0:
        return np.zeros((0, 3))
    aabb = model.geom_aabb[geoms]  # (n, 6): centre and half sizes, geom frame
    local = aabb[:, None, :3] + aabb[:, None, 3:] * _SIGNS[None]  # (n, 8, 3)
    rot = data.geom_xmat[geoms].reshape(-1, 3, 3)
    world = np.einsum("nij,nkj->nki", rot, local) + data.geom_xpos[geoms][:, None, :]
    return world.reshape(-1, 3)


def clip_states(cells: Sequence[TrialView], *, samples: int = 8) -> list[np.ndarray]:
    """``samples`` saved states of each trial (first and last included): what a clip shows."""
    out = []
    for trial in cells:
        n = len(trial.trajectory.qpos)
        out += [trial.trajectory.qpos[k] for k in sorted({round(x) for x in np.linspace(0, n - 1, min(n, samples))})]
    return out


def scene_points(model: mujoco.MjModel, states: Sequence[np.ndarray]) -> np.ndarray:
    """(n, 3) world corners [m] of the (oriented) bounding boxes of every gripper link and of the
    object in each of ``states`` ((nq,) qpos each): what a picture must show."""
    data = mujoco.MjData(model)
    grip, objs = _framed_geoms(model)
    g_ref = next(b for b in viewed_bodies(model) if model.body(b).name.endswith("g_ref"))
    obj = model.body("object").id
    pts = [np.zeros((0, 3))]
    for q in states:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pts.append(_corners(model, data, grip))
        if float(np.linalg.norm(data.xpos[obj] - data.xpos[g_ref])) < OBJECT_REACH:
            pts.append(_corners(model, data, objs))
    allp = np.concatenate(pts)
    if len(allp) == 0:
        raise InputError("nothing to frame: the scene has no visible gripper or object geoms")
    return allp


def gripper_anchor(model: mujoco.MjModel, states: Sequence[np.ndarray]) -> np.ndarray:
    """(3,) the mean world position [m] of the gripper frame ``g_ref`` over ``states``: the point
    every cell keeps at the same depth, so that the gripper has one size in all of them."""
    data = mujoco.MjData(model)
    g_ref = next(b for b in viewed_bodies(model) if model.body(b).name.endswith("g_ref"))
    out = np.zeros(3)
    for q in states:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out += data.xpos[g_ref]
    return out / max(1, len(states))


def scene_box(model: mujoco.MjModel, states: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) corners [m, world] of the axis-aligned box around :func:`scene_points`."""
    pts = scene_points(model, states)
    return pts.min(axis=0), pts.max(axis=0)


def fit_camera(points: np.ndarray, *, azimuth: float, elevation: float, fovy: float, aspect: float,
               margin: float, window: tuple[float, float, float, float] = (-1.0, 1.0, -1.0, 1.0),
               anchor: np.ndarray | None = None, distance: float | None = None) -> mujoco.MjvCamera:
    """A free camera looking along (``azimuth``, ``elevation``) [deg] at ``points`` ((n, 3) [m]).

    It is aimed so that the points' perspective image is centred in ``window`` (left, right,
    bottom, top in normalised image coordinates, -1 … 1: the part of the frame no banner covers)
    and placed at the nearest distance at which they fill it shrunk by ``margin`` — or at
    ``distance`` [m] when given (then only aimed). With ``anchor`` ((3,) [m]) the camera looks at
    the anchor's depth, so that ``distance`` is the anchor's depth: cells fitted with one anchor
    depth show it at one size. ``fovy`` [deg] is the vertical field of view and ``aspect`` the
    frame's width / height."""
    az, el = math.radians(azimuth), math.radians(elevation)
    fwd = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    right = np.array([math.sin(az), -math.cos(az), 0.0])  # forward x up: the image's +x
    up = np.cross(right, fwd)
    pts = np.asarray(points, float)
    tan_y = math.tan(math.radians(fovy) / 2)
    tan_x = tan_y * aspect
    left, rgt, bottom, top = window
    half_w, half_h = (rgt - left) / 2 / margin, (top - bottom) / 2 / margin
    mid_x, mid_y = (rgt + left) / 2, (top + bottom) / 2
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    radius = float(np.max(np.linalg.norm(pts - centre, axis=1))) or 1e-3
    if anchor is not None:  # the look-at point in the anchor's depth plane
        centre = centre + fwd * float((np.asarray(anchor, float) - centre) @ fwd)
        radius = float(np.max(np.linalg.norm(pts - centre, axis=1))) or 1e-3
    d = distance if distance is not None else radius / (tan_y * min(half_h, half_w * aspect))
    for _ in range(50):  # perspective: re-aim and re-distance until the image settles
        rel = pts - (centre - d * fwd)
        z = np.maximum(rel @ fwd, 1e-6)
        x, y = rel @ right / (z * tan_x), rel @ up / (z * tan_y)
        dx, dy = (x.max() + x.min()) / 2 - mid_x, (y.max() + y.min()) / 2 - mid_y
        centre = centre + right * dx * d * tan_x + up * dy * d * tan_y
        k = 1.0 if distance is not None else max((x.max() - x.min()) / 2 / half_w, (y.max() - y.min()) / 2 / half_h)
        d = max(d * k, radius * 1.01)  # never inside the points
        if abs(k - 1) < 1e-4 and abs(dx) < 1e-4 and abs(dy) < 1e-4:
            break
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = centre
    cam.azimuth, cam.elevation = azimuth, elevation
    cam.distance = d
    return cam


# -- drawing ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Banner:
    scale: float  # cv2 font scale
    thick: int  # stroke [px]
    width: int  # text width [px]
    text_h: int  # text height above the baseline [px]
    height: int  # the banner's height [px]
    pad: int  # padding around the text [px]


def _banner(h: int, w: int, text: str = "Ag") -> _Banner:
    """The label banner of an ``h`` x ``w`` px cell, sized with the cell."""
    import cv2

    scale = max(0.35, min(h, w) / 480 * 0.85)
    thick = 1 if scale < 0.6 else 2
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    pad = max(3, th // 3)
    return _Banner(scale, thick, tw, th, th + base + 2 * pad, pad)


def free_window(preset: MediaPreset) -> tuple[float, float, float, float]:
    """(left, right, bottom, top) of a cell in normalised image coordinates (-1 … 1) that neither
    the border nor the label banner covers: where the framing puts gripper and object."""
    h, w = preset.cell_height, preset.cell_width
    b = max(2, round(preset.border * min(h, w)))
    top = b
    if preset.labels:
        top = _banner(h, w).height
    return (-1 + 2 * b / w, 1 - 2 * b / w, -1 + 2 * b / h, 1 - 2 * top / h)


def label_cell(img: np.ndarray, text: str, colour: tuple[int, int, int], preset: MediaPreset) -> np.ndarray:
    """Border in the outcome colour and a banner with ``text`` (black on the colour), in place."""
    h, w = img.shape[:2]
    b = max(2, round(preset.border * min(h, w)))
    img[:b], img[-b:], img[:, :b], img[:, -b:] = colour, colour, colour, colour
    if preset.labels:
        import cv2

        bn = _banner(h, w, text)
        cv2.rectangle(img, (0, 0), (min(w - 1, bn.width + 2 * bn.pad + b), bn.height), colour, -1)
        cv2.putText(img, text, (b + bn.pad // 2, bn.text_h + bn.pad), cv2.FONT_HERSHEY_SIMPLEX, bn.scale, (0, 0, 0),
                    bn.thick, cv2.LINE_AA)
    return img


def cell_label(trial: TrialView, short: str, gravities: int) -> str:
    g = f" g{trial.trajectory.gravity_id}" if gravities > 1 else ""
    return f"{short}{g} {trial.outcome.value} {trial.score.score:.2f}"


# -- export -------------------------------------------------------------------------------------


class _PageRenderer:
    """Renders pages of cells from one renderer and floor shared by the whole export; each cell has
    its own camera aimed at its trial, all at one distance (one scale)."""

    def __init__(self, replay: RunReplay, cells: Sequence[TrialView], preset: MediaPreset, *,
                 still_at: float | None = None, still: bool = False) -> None:
        self.preset = preset
        cfg = RenderConfig(width=preset.cell_width, height=preset.cell_height, fps=preset.fps, overlay=False)
        self.r = TrialRenderer(replay.scene, cfg, floor=preset.floor)
        m = self.r.model
        self.quats = _quat_slices(m)
        self._still, self._still_at = still, still_at
        self._window = free_window(preset)
        # one scale for the whole export: the gripper's depth that the most demanding cell needs (a
        # first pass that keeps nothing per cell; each cell's camera is fitted again when its page renders)
        self.distance = max(self._fit(t).distance for t in cells)
        self.cameras: dict[str, mujoco.MjvCamera] = {}  # the current page's cells
        if preset.floor:  # under the lowest point of gripper and object at the start of any trial
            low = min(float(scene_box(m, [t.trajectory.qpos[0]])[0][2]) for t in cells)
            home = gripper_anchor(m, [cells[0].trajectory.qpos[0]])
            m.geom_pos[m.geom(FLOOR_GEOM).id] = [float(home[0]), float(home[1]), low - FLOOR_GAP]
        ids = [c.id for c in replay.candidates]
        self.short = short_ids(ids)
        self.gravities = len(replay.config.trial.gravity)

    def close(self) -> None:
        self.r.close()

    def _fit(self, trial: TrialView, distance: float | None = None) -> mujoco.MjvCamera:
        """A camera for the cell of ``trial`` (see :func:`fit_camera`; ``distance``: the gripper's depth)."""
        m, p = self.r.model, self.preset
        if self._still:  # frame the state shown
            states = [qpos_at(trial, _end(trial) if self._still_at is None else self._still_at, self.quats)]
        else:  # frame the whole trial: the camera stays put while the gripper lifts
            states = clip_states([trial])
        return fit_camera(scene_points(m, states), azimuth=p.azimuth, elevation=p.elevation,
                          fovy=float(m.vis.global_.fovy), aspect=p.cell_width / p.cell_height, margin=p.margin,
                          window=self._window, anchor=gripper_anchor(m, states), distance=distance)

    def camera(self, trial: TrialView) -> mujoco.MjvCamera:
        """The cell's camera: aimed at its trial, the gripper at the export's common depth."""
        cam = self.cameras.get(trial.key)
        if cam is None:
            cam = self.cameras[trial.key] = self._fit(trial, self.distance)
        return cam

    def cell(self, trial: TrialView, t: float | None) -> np.ndarray:
        """(cell h, cell w, 3) the trial at sim time ``t`` [s] (None: its last saved state)."""
        self.r.tint(outcome_rgb(trial.outcome))
        self.r.camera = self.camera(trial)
        tt = float(trial.trajectory.qpos_times[-1]) if t is None else t
        img = self.r.raw(qpos_at(trial, tt, self.quats))
        colour = outcome_rgb(trial.outcome)
        return label_cell(img, cell_label(trial, self.short[trial.candidate.id], self.gravities), colour, self.preset)


def _end(trial: TrialView) -> float:
    return float(trial.trajectory.qpos_times[-1])


def clip_frames(cells: Sequence[TrialView], preset: MediaPreset, slow_motion: float) -> int:
    """Video frames of one page of ``cells``: the longest trial at ``slow_motion``, then the hold."""
    longest = max(_end(t) for t in cells)
    return int(math.floor(longest * slow_motion * preset.fps + 1e-9)) + 1 + round(preset.hold * preset.fps)


def _check_options(kind: str, slow_motion: float) -> None:
    if kind not in KINDS:
        raise InputError(f"unknown media kind '{kind}': choose one of {', '.join(KINDS)}")
    if not (0.01 <= slow_motion <= 100) or not math.isfinite(slow_motion):
        raise InputError(f"slow motion must lie in [0.01, 100] (1 = real time, 4 = four times slower), got {slow_motion}")


def _check(cells: Sequence[TrialView]) -> None:
    for t in cells:
        if len(t.trajectory.qpos) == 0:
            raise InputError(f"trial {t.key} has no saved states to render (its run was made without qpos)")


def render_pages(replay: RunReplay, cells: Sequence[TrialView], out_dir: Path, *, name: str, kind: Kind = "clip",
                 preset: MediaPreset, slow_motion: float = 1.0, at: float | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 on_file: Callable[[Path], None] | None = None) -> list[Path]:
    """Write ``cells`` (one trial each) as pages of ``preset``'s grid to ``out_dir``: ``<name>.mp4``
    (``.png``), or ``<name>-p01.mp4``, … when they need several pages. Returns the files written;
    ``on_file(path)`` sees each as soon as it is whole (an interrupted page leaves no file)."""
    _check_options(kind, slow_motion)
    _check(cells)
    layout = plan_layout(len(cells), preset)
    groups = pages(cells, layout)
    total = sum(clip_frames(g, preset, slow_motion) for g in groups) if kind == "clip" else len(cells)
    done = 0
    if progress is not None:
        progress(0, total)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ext = ".mp4" if kind == "clip" else ".png"
    paths = [out_dir / (f"{name}{ext}" if len(groups) == 1 else f"{name}-p{i + 1:02d}{ext}") for i in range(len(groups))]
    pr = _PageRenderer(replay, cells, preset, still=kind == "still", still_at=at)
    cw, ch = layout.cell_width, layout.cell_height
    try:
        for path, group in zip(paths, groups, strict=True):
            pr.cameras.clear()  # bounded: only the current page's cameras are kept
            page = np.full((layout.height, layout.width, 3), 255, np.uint8)
            slots = [(i // layout.cols * ch, i % layout.cols * cw) for i in range(len(group))]
            if kind == "still":
                for (y, x), trial in zip(slots, group, strict=True):
                    page[y : y + ch, x : x + cw] = pr.cell(trial, at)
                    done += 1
                    if progress is not None:
                        progress(done, total)
                write_png(path, page)
                if on_file is not None:
                    on_file(path)
                continue
            n = clip_frames(group, preset, slow_motion)
            final = [False] * len(group)  # the cell shows its trial's last state already
            extra = ["-threads", str(preset.encoder_threads), "-x264-params",
                     f"rc-lookahead={preset.x264_lookahead}:sync-lookahead=0"]
            with VideoWriter(path, preset.fps, crf=preset.crf, preset=preset.x264_preset, extra=extra) as w:
                for f in range(n):
                    t = f / (preset.fps * slow_motion)
                    for i, ((y, x), trial) in enumerate(zip(slots, group, strict=True)):
                        if final[i]:
                            continue
                        page[y : y + ch, x : x + cw] = pr.cell(trial, t)
                        final[i] = t >= _end(trial)
                    w.add(page)
                    done += 1
                    if progress is not None:
                        progress(done, total)
            if on_file is not None:
                on_file(path)
    finally:
        pr.close()
    return paths


def export_media(run_dir: Path, candidate_ids: Sequence[str] | None, out_dir: Path, *,
                 kind: Literal["clip", "still"] = "clip", preset: str = "paper", slow_motion: float = 1.0,
                 progress: Callable[[int, int], None] | None = None, metric: MetricConfig | None = None,
                 name: str | None = None, at: float | None = None) -> list[Path]:
    """Render the selected candidates (None = all) of a run folder; returns the files written (mp4/png).

    ``candidate_ids``: candidate ids (each shows its worst gravity direction) or trial keys
    ``<id>/g<k>``; ``kind``: an H.264 clip or a PNG still per page; ``preset``: a name of
    :data:`PRESETS`; ``slow_motion``: video seconds per sim second (1 = real time);
    ``progress(done, total)``: called as frames (clips) or cells (stills) are done; ``metric``:
    labels under other thresholds (default: the run's); ``name``: file name stem (default
    ``<run folder>-<preset>``); ``at``: sim time [s] of a still (default: each trial's last state)."""
    p = get_preset(preset)
    _check_options(kind, slow_motion)
    if not offscreen_ready():  # mujoco was imported without an offscreen backend: render in a child
        return _export_in_child(run_dir, candidate_ids, out_dir, kind=kind, preset=preset, slow_motion=slow_motion,
                                progress=progress, metric=metric, name=name, at=at)
    replay = load_replay(Path(run_dir), metric=metric)
    cells = candidate_cells(replay, candidate_ids)
    stem = name or f"{Path(run_dir).resolve().name}-{p.name}"
    return render_pages(replay, cells, Path(out_dir), name=stem, kind=kind, preset=p, slow_motion=slow_motion, at=at,
                        progress=progress)


def _export_in_child(run_dir: Path, candidate_ids: Sequence[str] | None, out_dir: Path, *, kind: str, preset: str,
                     slow_motion: float, progress: Callable[[int, int], None] | None, metric: MetricConfig | None,
                     name: str | None, at: float | None) -> list[Path]:
    """:func:`export_media` in a fresh interpreter with ``MUJOCO_GL`` set from its start (mujoco picks
    its OpenGL backend when first imported). Progress and the files come back on the child's stdout."""
    import json
    import os
    import subprocess
    import sys
    import tempfile

    from pbss_engine.config import to_jsonable

    job = {"run_dir": str(run_dir), "candidate_ids": None if candidate_ids is None else list(candidate_ids),
           "out_dir": str(out_dir), "kind": kind, "preset": preset, "slow_motion": slow_motion, "name": name, "at": at,
           "metric": None if metric is None else to_jsonable(metric)}
    env = dict(os.environ)
    if env.get("MUJOCO_GL") not in ("egl", "osmesa"):
        env["MUJOCO_GL"] = "egl"
    env[_CHILD] = "1"
    files: list[Path] = []
    with tempfile.TemporaryFile("w+") as errf:  # a file, not a pipe: a chatty child cannot block on it
        proc = subprocess.Popen([sys.executable, "-m", "pbss_viz.paper_media", json.dumps(job)], env=env,
                                stdout=subprocess.PIPE, stderr=errf, text=True)
        assert proc.stdout is not None
        for line in proc.stdout:
            tag, _, rest = line.rstrip("\n").partition(" ")
            if tag == "progress" and progress is not None:
                done, total = rest.split()
                progress(int(done), int(total))
            elif tag == "file":
                files.append(Path(rest))
        proc.wait()
        errf.seek(0)
        err = errf.read().strip()
    if proc.returncode != 0:
        last = err.splitlines()[-1] if err else f"exit code {proc.returncode}"
        raise (InputError if proc.returncode == 2 else PbssError)(last.removeprefix("pbss: "))
    return files


_CHILD = "PBSS_MEDIA_GL_CHILD"


def _child_main(argv: Sequence[str]) -> int:
    import json
    import os
    import sys

    from pbss_engine.config import from_dict

    if not offscreen_ready():
        sys.stderr.write(f"pbss: {GL_HELP} (MUJOCO_GL={os.environ.get('MUJOCO_GL')} did not give one here)\n")
        return 1
    job = json.loads(argv[0])
    metric = None if job["metric"] is None else from_dict(MetricConfig, job["metric"])

    def report(done: int, total: int) -> None:
        sys.stdout.write(f"progress {done} {total}\n")
        sys.stdout.flush()

    try:
        files = export_media(Path(job["run_dir"]), job["candidate_ids"], Path(job["out_dir"]), kind=job["kind"],
                             preset=job["preset"], slow_motion=job["slow_motion"], progress=report, metric=metric,
                             name=job["name"], at=job["at"])
    except PbssError as e:
        sys.stderr.write(f"pbss: {e}\n")
        return 2 if isinstance(e, InputError) else 1
    for f in files:
        sys.stdout.write(f"file {f}\n")
    return 0


__all__ = ["KINDS", "MAX_FRAME", "PRESETS", "Layout", "MediaPreset", "candidate_cells", "export_media", "fit_camera",
           "get_preset", "label_cell", "plan_layout", "qpos_at", "gripper_anchor", "render_pages", "scene_box", "scene_points", "short_ids"]


if __name__ == "__main__":  # the child of _export_in_child: MUJOCO_GL is in its environment from the start
    import sys

    sys.exit(_child_main(sys.argv[1:]))
