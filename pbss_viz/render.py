"""Offscreen video of saved trials: frames from logged states, colour-coded like the paper's figures.

No display and no re-simulation: each frame sets ``data.qpos`` to a saved state, runs
``mj_kinematics`` and renders offscreen with ``mujoco.Renderer``. Offscreen OpenGL comes from EGL
(``MUJOCO_GL=egl``; Debian packages libegl1, libegl-mesa0, libgl1-mesa-dri) or OSMesa
(``MUJOCO_GL=osmesa``; libosmesa6). ``MUJOCO_GL`` must be set before mujoco is imported; the
``pbss`` command sets ``egl`` when it is unset.

Colours: green = good, red = failed (bad or fall), yellow = discovered. Every frame has a border in
the trial's colour, the object drawn in it, and a banner with candidate id, gravity id, outcome and
score. Clips are H.264 (libx264, yuv420p, faststart) through imageio-ffmpeg, so browsers play them.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from pbss_engine.errors import InputError, MissingDependencyError, PbssError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.progress import Reporter, task
from pbss_engine.trials.scene import Scene
from pbss_viz.palette import NEUTRAL, outcome_rgb
from pbss_viz.replay import TrialView

BACKGROUND = ((0.94, 0.95, 0.97), (0.70, 0.74, 0.80))  # skybox gradient, top and bottom
HOLD_SECONDS = 0.4  # a finished trial's last frame stays this long before the next trial


@dataclass(frozen=True)
class RenderConfig:
    """Frame size [px] (of one cell in a grid), camera, pacing and decoration."""

    width: int = 640
    height: int = 480
    camera: str = "front"
    fps: float = 25.0
    speed: float = 1.0  # sim seconds per video second
    border: float = 0.025  # border width, fraction of the shorter side
    overlay: bool = True
    tint_object: bool = True
    zoom: float = 0.7  # camera distance, relative to the scene's own camera

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise InputError(f"frame size must be even and at least 16x16 px, got {self.width}x{self.height}")
        if not self.fps > 0 or not self.speed > 0:
            raise InputError(f"fps and speed must be positive, got fps {self.fps}, speed {self.speed}")


GL_HELP = ("offscreen rendering needs MUJOCO_GL set before mujoco is imported: MUJOCO_GL=egl "
           "(apt install libegl1 libegl-mesa0 libgl1-mesa-dri) or MUJOCO_GL=osmesa (apt install libosmesa6)")


def gl_backend() -> str:
    """The OpenGL backend mujoco chose when it was imported: ``egl``, ``osmesa``, ``glfw``, … or ``none``."""
    from mujoco.rendering.classic import gl_context

    cls = getattr(gl_context, "GLContext", None)
    return "none" if cls is None else str(cls.__module__).rsplit(".", 1)[-1]


def offscreen_ready() -> bool:
    """Whether this process can render without a display (EGL or OSMesa, or GLFW with a display)."""
    backend = gl_backend()
    if backend in ("egl", "osmesa", "cgl", "wgl"):
        return True
    return backend == "glfw" and bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _check_gl() -> None:
    if not offscreen_ready():
        raise PbssError(f"{GL_HELP} (this process has mujoco's '{gl_backend()}' backend and no display)")


FLOOR_GEOM = "pbss_floor"  # the visual floor of :func:`render_model` (no collisions: pictures only)


def render_model(scene: Scene, *, zoom: float = 1.0, floor: bool = False) -> mujoco.MjModel:
    """The scene with a light backdrop, for pictures (same qpos layout as the scene); ``zoom`` < 1
    moves the cameras that closer to the gripper's home position. ``floor`` adds a chequered
    plane ``pbss_floor`` (visual only; move it with ``model.geom_pos``)."""
    spec = mujoco.MjSpec.from_file(scene.xml_path)
    target = np.asarray(scene.model.body_pos[scene.ids.g_ref_body], float)
    for cam in spec.cameras:
        cam.pos = (target + (np.asarray(cam.pos, float) - target) * zoom).tolist()
    spec.add_texture(name="pbss_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=list(BACKGROUND[0]),
                     rgb2=list(BACKGROUND[1]), width=64, height=64)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.6, 0.6, 0.6]
    if floor:
        spec.add_texture(name="pbss_floor_tex", type=mujoco.mjtTexture.mjTEXTURE_2D,
                         builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.86, 0.87, 0.89],
                         rgb2=[0.78, 0.80, 0.83], width=64, height=64)
        spec.add_material(name="pbss_floor_mat", textures=["", "pbss_floor_tex"], texrepeat=[40, 40],
                          reflectance=0.05)
        spec.worldbody.add_geom(name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05],
                                material="pbss_floor_mat", contype=0, conaffinity=0, group=0)
        for light in spec.lights:  # a plain floor: the lights' hard shadows on it read as objects
            light.castshadow = False
    m = spec.compile()
    assert m.nq == scene.model.nq
    return m


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Ctrl-C and SIGTERM wait for the end of the block (in the main thread, where Python runs
    signal handlers): a signal that arrives meanwhile is raised again when the block is done."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def hold(signum: int, frame: object) -> None:
        pending.append(signum)

    saved = {s: signal.signal(s, hold) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        if pending:
            signal.raise_signal(pending[0])  # the command's own handler runs now


class TrialRenderer:
    """Renders decorated frames of saved trials. Use as a context manager (frees the GL context)."""

    def __init__(self, scene: Scene, cfg: RenderConfig | None = None, *, floor: bool = False) -> None:
        _check_gl()
        self.cfg = cfg or RenderConfig()
        self.model = render_model(scene, zoom=self.cfg.zoom, floor=floor)
        self.data = mujoco.MjData(self.model)
        if self.cfg.camera not in [self.model.camera(i).name for i in range(self.model.ncam)]:
            names = ", ".join(self.model.camera(i).name for i in range(self.model.ncam)) or "none"
            raise InputError(f"no camera '{self.cfg.camera}' in the scene: choose one of {names}")
        try:
            self.renderer = mujoco.Renderer(self.model, self.cfg.height, self.cfg.width)
        except Exception as e:  # GL context creation failures carry no common type
            raise PbssError(f"offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {e}") from e
        self._object_geom = _object_visual_geom(self.model)
        self._object_rgba = self.model.geom_rgba[self._object_geom].copy() if self._object_geom >= 0 else None
        self._object_mat = int(self.model.geom_matid[self._object_geom]) if self._object_geom >= 0 else -1
        self.camera: str | mujoco.MjvCamera = self.cfg.camera  # a scene camera's name, or a free camera

    def close(self) -> None:
        with uninterrupted():  # a GL context freed half-way fails again when collected, noisily
            self.renderer.close()

    def __enter__(self) -> TrialRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def tint(self, rgb: tuple[int, int, int] | None) -> None:
        """Draw the object in ``rgb`` (None: its own material) from the next frame on."""
        self._tint(rgb)

    def _tint(self, rgb: tuple[int, int, int] | None) -> None:
        if self._object_geom < 0:
            return
        g = self._object_geom
        if rgb is None:
            self.model.geom_matid[g] = self._object_mat
            self.model.geom_rgba[g] = self._object_rgba
        else:
            self.model.geom_matid[g] = -1
            self.model.geom_rgba[g] = [rgb[0] / 255, rgb[1] / 255, rgb[2] / 255, 1.0]

    def raw(self, qpos: np.ndarray) -> np.ndarray:
        """(height, width, 3) uint8 image of one state."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self.camera)
        return np.asarray(self.renderer.render()).copy()

    def frame(self, trial: TrialView, k: int) -> np.ndarray:
        """Trial ``trial`` at saved frame ``k``, decorated."""
        colour = outcome_rgb(trial.outcome)
        self._tint(colour if self.cfg.tint_object else None)
        img = self.raw(trial.trajectory.qpos[k])
        return decorate(img, trial, float(trial.trajectory.qpos_times[k]), colour, self.cfg)

    def frame_indices(self, trial: TrialView) -> list[int]:
        """Saved-frame index of each video frame (sim time advances ``speed / fps`` per frame)."""
        qt = np.asarray(trial.trajectory.qpos_times, float)
        if len(qt) == 0:
            return []
        n = int(math.floor(qt[-1] * self.cfg.fps / self.cfg.speed + 1e-9)) + 1
        t = np.arange(n) * self.cfg.speed / self.cfg.fps
        return [int(i) for i in np.clip(np.searchsorted(qt, t - 1e-9), 0, len(qt) - 1)]

    def frames(self, trial: TrialView) -> Iterator[np.ndarray]:
        for k in self.frame_indices(trial):
            yield self.frame(trial, k)

    def still(self, trial: TrialView, at: float | None = None) -> np.ndarray:
        """One decorated frame at sim time ``at`` (default: the last saved state)."""
        qt = np.asarray(trial.trajectory.qpos_times, float)
        if len(qt) == 0:
            raise InputError(f"trial {trial.key} has no saved states to render")
        k = len(qt) - 1 if at is None else int(np.clip(np.searchsorted(qt, at - 1e-9), 0, len(qt) - 1))
        return self.frame(trial, k)


def _object_visual_geom(m: mujoco.MjModel) -> int:
    try:
        return int(m.geom("object_visual").id)
    except KeyError:
        return -1


def decorate(img: np.ndarray, trial: TrialView, t: float, colour: tuple[int, int, int], cfg: RenderConfig) -> np.ndarray:
    """Border in the outcome colour and a banner: candidate id, gravity id, outcome, score, time."""
    out = np.ascontiguousarray(img)
    h, w = out.shape[:2]
    b = max(2, round(cfg.border * min(h, w)))
    out[:b], out[-b:], out[:, :b], out[:, -b:] = colour, colour, colour, colour
    if cfg.overlay:
        import cv2

        text = f"{trial.candidate.id}  g{trial.trajectory.gravity_id}  {trial.outcome.value}  {trial.score.score:.3f}"
        scale = max(0.3, min(h, w) / 480 * 0.6)
        thick = 1 if scale < 0.6 else 2
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
        bh = th + base + 2 * b
        cv2.rectangle(out, (0, 0), (min(w, tw + 3 * b), bh), colour, -1)
        cv2.putText(out, text, (b + b // 2, th + b), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), thick, cv2.LINE_AA)
        stamp = f"t = {t:.2f} s"
        (sw, sh), sb = cv2.getTextSize(stamp, cv2.FONT_HERSHEY_SIMPLEX, scale * 0.8, 1)
        cv2.putText(out, stamp, (w - sw - 2 * b, h - 2 * b), cv2.FONT_HERSHEY_SIMPLEX, scale * 0.8, (20, 20, 20), 1,
                    cv2.LINE_AA)
    return out


def grid(images: Sequence[np.ndarray], cols: int, *, fill: tuple[int, int, int] = (255, 255, 255)) -> np.ndarray:
    """Tile equal-size images, ``cols`` per row (empty cells in ``fill``)."""
    if not images:
        raise InputError("nothing to tile: no trials selected")
    cols = max(1, min(cols, len(images)))
    rows = math.ceil(len(images) / cols)
    h, w = images[0].shape[:2]
    out = np.empty((rows * h, cols * w, 3), np.uint8)
    out[:] = fill
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = im
    return out


class VideoWriter:
    """H.264 MP4 (libx264, yuv420p, +faststart) through imageio-ffmpeg.

    The clip is written under a temporary name beside ``path`` (``<stem>.partial.mp4``) and renamed
    to ``path`` when the ``with`` block ends normally, so a file at ``path`` is always a whole clip.
    A block left by an exception (Ctrl-C, SIGTERM, an error) stops ffmpeg at once, without
    encoding what it buffered, and removes the unfinished file; a clip already at ``path`` stays.
    """

    def __init__(self, path: Path | str, fps: float, *, crf: int = 20, preset: str = "veryfast",
                 extra: Sequence[str] = ()) -> None:
        try:
            import imageio.v2 as imageio
        except ImportError as e:  # pragma: no cover
            raise MissingDependencyError("imageio-ffmpeg", "video export") from e
        self.path = Path(path)
        self.partial = self.path.with_name(f"{self.path.stem}.partial{self.path.suffix}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._w: Any = imageio.get_writer(
            str(self.partial), format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
            macro_block_size=2, quality=None, ffmpeg_log_level="error",
            ffmpeg_params=["-crf", str(crf), "-preset", preset, *extra, "-movflags", "+faststart"],
        )
        self.frames = 0

    def add(self, img: np.ndarray) -> None:
        if self.frames == 0:  # the first frame starts ffmpeg: a signal during that fork would be lost
            with uninterrupted():  # (Python ignores exceptions raised in logging's at-fork hooks)
                self._w.append_data(img)
        else:
            self._w.append_data(img)
        self.frames += 1

    def close(self) -> None:
        """Finish the clip (ffmpeg encodes what it buffered) and move it to ``path``."""
        try:
            self._w.close()
            os.replace(self.partial, self.path)
        except BaseException:  # interrupted while finishing: no half clip is left either
            self.abort()
            raise

    def abort(self) -> None:
        """Stop ffmpeg now and remove the unfinished clip."""
        # imageio-ffmpeg kills ffmpeg at once when its frame generator is interrupted, where a plain
        # close waits for it to encode every buffered frame (seconds for a 4K page)
        gen = getattr(self._w, "_write_gen", None)
        if gen is not None:
            with contextlib.suppress(KeyboardInterrupt, StopIteration):
                gen.throw(KeyboardInterrupt())
            self._w._write_gen = None
        try:
            self._w.close()
        finally:
            self.partial.unlink(missing_ok=True)

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


MAX_FRAME = (3840, 2160)  # px: the largest frame written (4K UHD); larger grids become pages


def capped_grid(n: int, cols: int, width: int, height: int) -> tuple[int, int]:
    """(columns, cells per page) of a grid of ``n`` cells of ``width`` x ``height`` px asked to have
    ``cols`` columns, so that no page exceeds :data:`MAX_FRAME`."""
    cols = max(1, min(cols, n, MAX_FRAME[0] // width or 1))
    return cols, cols * max(1, MAX_FRAME[1] // height)


def page_paths(out: Path | str, pages: int) -> list[Path]:
    """``out`` itself for one page, else ``<stem>-p01<suffix>``, ``-p02``, … beside it."""
    p = Path(out)
    if pages <= 1:
        return [p]
    return [p.with_name(f"{p.stem}-p{i + 1:02d}{p.suffix}") for i in range(pages)]


def write_clip(scene: Scene, trials: Sequence[TrialView], out: Path | str, *, cfg: RenderConfig | None = None,
               cols: int | None = None, reporter: Reporter | None = None) -> int:
    """Render ``trials`` to ``out`` (.mp4): one after another, or time-synced in a grid of ``cols``
    columns. Returns the number of video frames; ``reporter`` is told the frames done."""
    if not trials:
        raise InputError("no trials selected to render: check --trials")
    cfg = cfg or RenderConfig()
    # the writer is left last: the clip moves into place once the renderer is closed, with nothing after
    with VideoWriter(out, cfg.fps) as w, TrialRenderer(scene, cfg) as r:
        hold = max(1, round(HOLD_SECONDS * cfg.fps))
        what = f"rendering {Path(out).name}"
        if cols is None:
            total = sum(len(fi) + hold if (fi := r.frame_indices(t)) else 0 for t in trials)
            with task(reporter, what, total=total, unit="frames") as progress:
                for t in trials:
                    last = None
                    for img in r.frames(t):
                        w.add(img)
                        last = img
                        progress.update(w.frames)
                    for _ in range(hold if last is not None else 0):
                        w.add(last)  # type: ignore[arg-type]
                    progress.update(w.frames)
        else:
            plans = [r.frame_indices(t) for t in trials]
            n = max(len(p) for p in plans) + hold
            ended: dict[int, np.ndarray] = {}  # cells whose trial has ended: rendered once, then reused
            with task(reporter, what, total=n, unit="frames") as progress:
                for f in range(n):
                    cells = []
                    for i, (t, p) in enumerate(zip(trials, plans, strict=True)):
                        if i not in ended:
                            cell = r.frame(t, p[min(f, len(p) - 1)])
                            if f < len(p) - 1:
                                cells.append(cell)
                                continue
                            ended[i] = cell
                        cells.append(ended[i])
                    w.add(grid(cells, cols))
                    progress.update(f + 1)
        return w.frames


def write_still(scene: Scene, trials: Sequence[TrialView], out: Path | str, *, cfg: RenderConfig | None = None,
                cols: int | None = None, at: float | None = None) -> Path:
    """One PNG: a trial's frame at ``at`` [s] (default: its last state), or a grid of them."""
    if not trials:
        raise InputError("no trials selected to render: check --trials")
    with TrialRenderer(scene, cfg) as r:
        cells = [r.still(t, at) for t in trials]
    img = cells[0] if len(cells) == 1 else grid(cells, cols or math.ceil(math.sqrt(len(cells))))
    p = Path(out)
    write_png(p, img)
    return p


def write_png(path: Path, img: np.ndarray) -> None:
    """``img`` (h, w, 3) uint8 as a PNG at ``path``, atomically: an interrupted write leaves no half file."""
    import imageio.v2 as imageio

    atomic_write_bytes(path, imageio.imwrite("<bytes>", img, format="PNG"))


__all__ = ["MAX_FRAME", "NEUTRAL", "RenderConfig", "capped_grid", "page_paths", "TrialRenderer", "VideoWriter", "decorate", "grid", "render_model",
           "write_clip", "write_png", "write_still"]
