"""The inspector's commands: ``pbss app``, ``view``, ``video``, ``thresholds``, ``interactive`` and the
``pbss run`` options ``--rerun``, ``--rerun-connect``, ``--mcap``, ``--video`` and ``--mode interactive``.

Handlers print; everything they call is library code that does not. Heavy imports (rerun, mujoco,
meshcat, foxglove) happen inside the handlers, so ``pbss --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
import webbrowser
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

from pbss_engine.errors import InputError

# -- shared flags ---------------------------------------------------------------------------------


def _add_metric_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("thresholds (default: the run's own)")
    g.add_argument("--pos-th", type=float, default=None, metavar="M",
                   help="mean movement per record interval [m] that scores St = 0 (default: the run's)")
    g.add_argument("--rot-th", type=float, default=None,
                   help="mean 1 - (q.q')^2 per record interval that scores Sr = 0 (default: the run's)")
    g.add_argument("--threshold", type=float, default=None,
                   help="score at or above which a grasp is good, 0..1 (default: the run's)")
    g.add_argument("--discovered-threshold", type=float, default=None,
                   help="second-half score at or above which a failed grasp counts as discovered (default: the run's)")
    g.add_argument("--w-t", type=float, default=None,
                   help="translation weight, 0..1; rotation weight = 1 - w_t (default: the run's)")


def _metric_overridden(args: argparse.Namespace) -> bool:
    return any(getattr(args, k, None) is not None for k in ("pos_th", "rot_th", "threshold", "discovered_threshold",
                                                            "w_t"))


def _metric(args: argparse.Namespace, run_dir: Path) -> Any:
    """The run's metric with the command line's overrides (None when there are none)."""
    if not _metric_overridden(args):
        return None
    from pbss_engine.cli.args import metric_from_args
    from pbss_engine.orchestration.run_folder import load_run

    return metric_from_args(args, load_run(run_dir).config.metric)


def _add_quiet(p: argparse.ArgumentParser) -> None:
    from pbss_engine.cli.args import add_quiet

    add_quiet(p)


def _add_browser_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
    p.add_argument("--no-browser", action="store_true", help="only print the URL (default: open a browser)")


def _open(url: str, args: argparse.Namespace) -> None:
    from pbss_viz.view import can_open_browser

    print(url, flush=True)
    if not getattr(args, "no_browser", False) and can_open_browser():
        webbrowser.open(url, new=2)


def _reporter(args: argparse.Namespace) -> Any:
    from pbss_engine.cli.progress import TerminalReporter

    return TerminalReporter(enabled=not getattr(args, "quiet", False))


def _render_cfg(args: argparse.Namespace) -> Any:
    from pbss_viz.render import RenderConfig

    return RenderConfig(width=args.width, height=args.height, camera=args.camera, fps=args.fps, speed=args.speed,
                        overlay=not args.no_overlay)


# -- commands -------------------------------------------------------------------------------------


def add_commands(sub: Any) -> None:
    p = sub.add_parser("view", help="replay a run (or an .rrd / .mcap) in rerun's web viewer on 127.0.0.1",
                       description="Serve a run folder (logged to RUN/viz/run.rrd on first use), an .rrd or an "
                                   ".mcap in rerun's web viewer on 127.0.0.1.")
    p.add_argument("source", type=Path, nargs="?", help="run folder, .rrd or .mcap (omit with --live)")
    _add_quiet(p)
    _add_browser_args(p)
    p.add_argument("--grpc-port", type=int, default=0, help="the viewer's data port (default: a free one)")
    p.add_argument("--rebuild", action="store_true", help="re-log a run folder's viz/run.rrd even if up to date (default: reuse it)")
    p.add_argument("--trials", default="all", help="a run folder's trials to log, as `pbss video --trials` (default: all)")
    p.add_argument("--live", action="store_true",
                   help="an empty viewer to stream into: pbss run ... --rerun-connect <the printed URL> (default: off)")
    p.add_argument("--serve-for", type=float, default=None, metavar="SECONDS",
                   help="stop after this long (default: until Ctrl-C)")
    p.set_defaults(handler=cmd_view)

    p = sub.add_parser("video", help="render saved trials to an H.264 clip (or a PNG), colour-coded by outcome",
                       description="Render a finished run's saved trials offscreen (no simulation): one clip, "
                                   "a grid, one clip per trial or a still, each trial framed in its outcome's colour.")
    p.add_argument("run_dir", type=Path, help="run folder of `pbss run`")
    p.add_argument("--trials", default="all",
                   help="all, good, failed (bad or fall), discovered, or comma-separated candidate ids / id/gK "
                        "(default: all)")
    p.add_argument("--max-trials", type=int, default=None, metavar="N",
                   help="at most this many of the selected trials (with --preset: candidates; default: all)")
    p.add_argument("--out", type=Path, default=None, help="clip path (default: RUN_DIR/viz/<trials>.mp4)")
    p.add_argument("--grid", type=int, default=None, metavar="COLS", help="a montage of the trials, COLS per row (default: one after another)")
    p.add_argument("--png", type=Path, default=None, help="write one still PNG (a grid when several trials) instead of a clip (default: a clip)")
    p.add_argument("--per-trial", type=Path, default=None, metavar="DIR",
                   help="one clip per trial into DIR (<candidate id>_g<gravity id>.mp4) instead (default: one clip)")
    p.add_argument("--at", type=float, default=None, help="sim time [s] of the still (default: the last state)")
    p.add_argument("--width", type=int, default=640, help="frame (grid cell) width [px] (default: 640)")
    p.add_argument("--height", type=int, default=480, help="frame (grid cell) height [px] (default: 480)")
    p.add_argument("--fps", type=float, default=25.0, help="video frames per second (default: 25)")
    p.add_argument("--speed", type=float, default=1.0, help="sim seconds per video second (default: 1)")
    p.add_argument("--camera", default="front", help="camera of the scene to render from (default: front)")
    p.add_argument("--no-overlay", action="store_true", help="border only, no text banner (default: banner)")
    p.add_argument("--preset", default=None, metavar="NAME",
                   help="publishable media: paper (640x480 px cells, pages <= 3840x2160 px, 30 fps), slides "
                        "(480x360 px, 1920x1080 px pages) or preview (320x240 px, 1280x720 px, 20 fps); one cell per "
                        "candidate (its worst gravity direction), short ids, a camera fitted to gripper and object, "
                        "a floor; --out is a folder or a .mp4 name (pages add -p01, -p02, ...); the preset sets "
                        "--width, --height, --fps and --camera (default: none, the per-trial layout)")
    p.add_argument("--slow-motion", type=float, default=1.0, metavar="FACTOR",
                   help="video seconds per sim second (4 = four times slower; with --preset frames between saved "
                        "states are interpolated, without it --speed is divided by FACTOR; default: 1, real time)")
    _add_quiet(p)
    _add_metric_args(p)
    p.set_defaults(handler=cmd_video)

    p = sub.add_parser("thresholds", help="sweep pos_th, rot_th and the score threshold: plot and table of label changes",
                       description="Re-score a finished run over a range of each threshold (no simulation) and "
                                   "show how many labels change: thresholds.png and thresholds.csv.")
    p.add_argument("run_dir", type=Path, help="run folder of `pbss run`")
    p.add_argument("--out", type=Path, default=None, help="folder for thresholds.png/.csv (default: RUN_DIR/viz)")
    p.add_argument("--points", type=int, default=13, help="values per threshold (default: 13)")
    p.add_argument("--params", default="pos_th,rot_th,threshold", help="which thresholds to sweep, comma-separated (default: pos_th,rot_th,threshold)")
    p.add_argument("--relog", action="store_true",
                   help="with threshold flags: write OUT/rescored.rrd (and .mcap) with the new labels and colours (default: off)")
    p.add_argument("--view", action="store_true", help="with --relog: serve the re-labelled run at once (default: off)")
    _add_browser_args(p)
    _add_metric_args(p)
    p.set_defaults(handler=cmd_thresholds)

    p = sub.add_parser("interactive", help="run a run's candidates live in the browser (pause, step, skip, jump)",
                       description="Simulate a finished run's candidates again, live, in a page on 127.0.0.1 "
                                   "with pause, step, skip and jump controls.")
    p.add_argument("run_dir", type=Path, help="run folder of `pbss run`")
    p.add_argument("--candidates", default="all",
                   help="all, good, failed, discovered (by the run's labels) or comma-separated candidate ids (default: all)")
    _add_interactive_args(p)
    _add_metric_args(p)
    p.set_defaults(handler=cmd_interactive)

    p = sub.add_parser("app", help="the grasp-debugging app: every run under FOLDERs in one page on 127.0.0.1",
                       description="Serve one browser page over every run folder and batch dataset under the "
                                   "FOLDERs: the trials table, 3D replay, live thresholds, compare, export and "
                                   "live mode, plus a JSON API (docs/app.md). Listens on 127.0.0.1 only.")
    p.add_argument("folders", type=Path, nargs="*", metavar="FOLDER",
                   help="folders of run folders and batch datasets (default: recordings/)")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: 0, a free one)")
    p.add_argument("--no-browser", action="store_true", help="only print the URL (default: open a browser when "
                   "a display is available)")
    p.add_argument("--serve-for", type=float, default=None, metavar="SECONDS",
                   help="stop after this long [s] (default: until Ctrl-C)")
    p.set_defaults(handler=cmd_app)


def cmd_app(args: argparse.Namespace) -> int:
    if _needs_gl_child():  # the page's export renders offscreen
        return _gl_subprocess(sys.argv[1:])
    from pbss_viz.app_server import AppServer

    _exit_on_sigterm()
    folders = list(args.folders) or [Path("recordings")]
    with AppServer(folders, port=args.port) as server:
        n = len(server.app.runs.listing.listing()["runs"])
        print(f"pbss app: {n} run(s) under {', '.join(str(f) for f in folders)}", flush=True)
        _open(server.url, args)
        _wait(args.serve_for)
    return 0


def _add_interactive_args(p: argparse.ArgumentParser, *, in_run: bool = False) -> None:
    g = p.add_argument_group("interactive mode" + (" (--mode interactive)" if in_run else ""))
    if in_run:
        g.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: a free one)")
        g.add_argument("--no-browser", action="store_true", help="only print the URL (default: open a browser)")
    else:
        _add_browser_args(p)
    g.add_argument("--start-paused", action="store_true",
                   help="hold at the first step until Resume or Step is pressed (default: run once a browser connects)")
    g.add_argument("--no-wait", action="store_true",
                   help="start at once, without waiting for a browser to connect (default: wait, see --wait-timeout)")
    g.add_argument("--wait-timeout", type=float, default=None, metavar="SECONDS",
                   help="start after this many seconds even if no browser connected (default: wait until one does)")
    g.add_argument("--speed", type=float, default=1.0, help="multiple of wall-clock time (default: 1)")
    g.add_argument("--exit-when-done", action="store_true", help="exit after the last candidate (default: wait)")


def _exit_on_sigterm() -> None:
    """SIGTERM ends a serving command like Ctrl-C does: through ``finally``, servers closed."""
    import signal

    def stop(signum: int, frame: object) -> None:
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)


def cmd_view(args: argparse.Namespace) -> int:
    from pbss_viz.view import recording_for, serve

    _exit_on_sigterm()

    if args.live:
        source = None
    elif args.source is None:
        raise InputError("pbss view needs a run folder, an .rrd or an .mcap (or --live)")
    else:
        source = recording_for(args.source, rebuild=args.rebuild, trials=args.trials, reporter=_reporter(args))
    with serve(source, web_port=args.port, grpc_port=args.grpc_port) as server:
        if source is not None:
            print(f"serving {source}", flush=True)
        else:
            print(f"live viewer: stream into it with  pbss run ... --rerun-connect {server.grpc_url}", flush=True)
        _open(server.url, args)
        _wait(args.serve_for, server.proc)
    return 0


def _wait(seconds: float | None, proc: Any = None) -> None:
    deadline = math.inf if seconds is None else time.monotonic() + seconds
    try:
        while time.monotonic() < deadline and (proc is None or proc.poll() is None):
            time.sleep(0.2)
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)


def _gl_subprocess(argv: Sequence[str]) -> int:
    """Run ``pbss ARGV`` in a fresh interpreter with MUJOCO_GL set from its start.

    mujoco picks its OpenGL backend when first imported; ``pbss`` imports it before this plugin can
    set MUJOCO_GL, so where that left no offscreen backend the rendering runs in a child process.
    """
    import os
    import subprocess

    env = dict(os.environ)
    env["MUJOCO_GL"] = env.get("MUJOCO_GL") or "egl"
    env[_CHILD] = "1"
    from pbss_viz.render import uninterrupted

    child = None
    try:
        # a signal during the fork would be lost (Python ignores exceptions raised in logging's
        # at-fork hooks) and the child left to finish: it is held, and raised once the child exists
        with uninterrupted():
            child = subprocess.Popen([sys.executable, "-m", "pbss_engine.cli", *argv], env=env)
        return child.wait()
    except KeyboardInterrupt as e:
        if child is None:
            raise
        # the child stops as it would by itself (its finished files kept, one line said) and its exit
        # status is ours. Ctrl-C reached it too (one process group); a SIGTERM to this process is passed on.
        if type(e) is not KeyboardInterrupt:
            child.terminate()
        try:
            return child.wait(30)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
            raise e from None


_CHILD = "PBSS_VIZ_GL_CHILD"


def _needs_gl_child() -> bool:
    import os

    from pbss_viz.render import offscreen_ready

    return not offscreen_ready() and not os.environ.get(_CHILD)


def _clip_per_trial(replay: Any, trials: Sequence[Any], folder: Path, *, cfg: Any, reporter: Any,
                    t0: float) -> None:
    """One clip per trial into ``folder`` (``<candidate id>_g<gravity id>.mp4``), and the line saying so."""
    from pbss_engine.progress import task
    from pbss_viz.render import write_clip

    done: list[Path] = []
    with _stop_rendering(done), \
            task(reporter, f"rendering one clip per trial into {folder}", total=len(trials), unit="clips") as progress:
        for i, t in enumerate(trials):
            path = folder / f"{t.candidate.id}_g{t.trajectory.gravity_id}.mp4"
            write_clip(replay.scene, [t], path, cfg=cfg)
            done.append(path)
            progress.update(i + 1)
    print(f"{len(trials)} clips in {time.perf_counter() - t0:.1f} s -> {folder}")


@contextlib.contextmanager
def _stop_rendering(done: list[Path]) -> Iterator[None]:
    """Ctrl-C or SIGTERM while rendering: the files in ``done`` (finished) stay, the unfinished one is
    removed by its writer, and ``pbss`` says so in one line (exit 130 or 143)."""
    try:
        yield
    except KeyboardInterrupt as e:  # SIGTERM arrives as pbss_engine.cli.Terminated, a KeyboardInterrupt
        kept = ("no file was finished" if not done else f"kept the finished {done[0]}" if len(done) == 1
                else f"kept the {len(done)} finished files {done[0]} … {done[-1].name}")
        raise type(e)(f"rendering stopped: {kept}; the unfinished one was removed") from None


def cmd_video(args: argparse.Namespace) -> int:
    if _needs_gl_child():
        return _gl_subprocess(sys.argv[1:])
    from dataclasses import replace

    from pbss_viz.render import capped_grid, page_paths, write_clip, write_still
    from pbss_viz.replay import load_replay, select_trials

    if not (0.01 <= args.slow_motion <= 100):
        raise InputError(f"--slow-motion must lie in [0.01, 100] (1 = real time), got {args.slow_motion}")
    if args.preset is not None:
        from pbss_viz.paper_media import get_preset

        get_preset(args.preset)  # an unknown name fails before the run loads
        if args.per_trial is not None or args.grid is not None:
            raise InputError("--preset lays out its own grid: drop --grid / --per-trial, or drop --preset")
    replay = load_replay(args.run_dir, metric=_metric(args, args.run_dir))
    trials = select_trials(replay.trials, args.trials, limit=None if args.preset else args.max_trials)
    if not trials:
        raise InputError(f"no {args.trials} trials in {args.run_dir}: choose another --trials")
    if args.preset is not None:
        return _video_preset(args, replay, trials)
    cfg = _render_cfg(args)
    reporter = _reporter(args)
    cfg = replace(cfg, speed=cfg.speed / args.slow_motion)
    t0 = time.perf_counter()
    done: list[Path] = []  # the files finished so far (kept when rendering is stopped)
    if args.per_trial is not None:
        _clip_per_trial(replay, trials, args.per_trial, cfg=cfg, reporter=reporter, t0=t0)
        return 0
    if args.png is not None:
        cols = args.grid or math.ceil(math.sqrt(len(trials)))
        cols, per_page = capped_grid(len(trials), cols, cfg.width, cfg.height)
        groups = [trials[i : i + per_page] for i in range(0, len(trials), per_page)]
        with _stop_rendering(done):
            for path, group in zip(page_paths(args.png, len(groups)), groups, strict=True):
                done.append(write_still(replay.scene, group, path, cfg=cfg, cols=cols, at=args.at))
                print(f"{len(group)} trial(s) -> {done[-1]}", flush=True)
        return 0
    label = args.trials if args.trials in ("all", "good", "failed", "discovered") else "trials"
    out = args.out or Path(args.run_dir) / "viz" / f"{label}{'-grid' if args.grid else ''}.mp4"
    if args.grid is None:
        groups, cols = [trials], None
    else:  # a grid larger than 4K is split into pages (players refuse larger frames)
        cols, per_page = capped_grid(len(trials), args.grid, cfg.width, cfg.height)
        groups = [trials[i : i + per_page] for i in range(0, len(trials), per_page)]
    with _stop_rendering(done):
        for path, group in zip(page_paths(out, len(groups)), groups, strict=True):
            n = write_clip(replay.scene, group, path, cfg=cfg, cols=cols, reporter=reporter)
            done.append(path)
            print(f"{len(group)} trial(s), {n} frames ({n / cfg.fps:.1f} s) in {time.perf_counter() - t0:.1f} s -> {path}",
                  flush=True)
    return 0


def _preset_cells(replay: Any, trials: Sequence[Any], limit: int | None) -> list[str]:
    """One trial key per candidate among the selected ``trials``: the candidate's worst gravity
    direction when it is selected, else its lowest-scoring selected one."""
    worst = {r.candidate_id: r.worst for r in replay.results}
    chosen: dict[str, Any] = {}
    for t in trials:
        cid = t.candidate.id
        best = chosen.get(cid)
        if best is None or (best.trajectory.gravity_id != worst.get(cid) and
                            (t.trajectory.gravity_id == worst.get(cid) or t.score.score < best.score.score)):
            chosen[cid] = t
    keys = [t.key for t in chosen.values()]
    return keys[:limit] if limit else keys


def _video_preset(args: argparse.Namespace, replay: Any, trials: Sequence[Any]) -> int:
    from pbss_viz.paper_media import candidate_cells, get_preset, render_pages

    preset = get_preset(args.preset)
    cells = candidate_cells(replay, _preset_cells(replay, trials, args.max_trials))
    label = args.trials if args.trials in ("all", "good", "failed", "discovered") else "trials"
    kind: Literal["clip", "still"] = "still" if args.png is not None else "clip"
    target = args.png if args.png is not None else args.out
    if target is not None and Path(target).suffix.lower() in (".mp4", ".png"):
        folder, name = Path(target).parent, Path(target).stem
    else:
        folder, name = Path(target or Path(args.run_dir) / "viz" / "media"), f"{label}-{preset.name}"
    t0 = time.perf_counter()
    done: list[Path] = []
    with _stop_rendering(done):
        files = render_pages(replay, cells, folder, name=name, kind=kind, preset=preset, slow_motion=args.slow_motion,
                             at=args.at, on_file=done.append)
    print(f"{len(cells)} candidate(s) ({len(trials)} trial(s) selected) on {len(files)} page(s) in "
          f"{time.perf_counter() - t0:.1f} s -> " + ", ".join(str(f) for f in files))
    return 0


def cmd_thresholds(args: argparse.Namespace) -> int:
    from pbss_viz import thresholds as th
    from pbss_viz.replay import load_replay

    out = args.out or Path(args.run_dir) / "viz"
    replay = load_replay(args.run_dir)
    params = [p.strip() for p in args.params.split(",") if p.strip()]
    for p in params:
        if p not in th.PARAMS:
            raise InputError(f"unknown threshold '{p}' in --params: choose from {', '.join(th.PARAMS)}")
    t0 = time.perf_counter()
    rows = th.sweep(replay, params=params, points=args.points)
    csv_path = th.write_table(rows, out / "thresholds.csv")
    png = th.plot(rows, out / "thresholds.png", title=f"{Path(args.run_dir).name}: {len(replay.results)} candidates, "
                  f"{len(replay.trials)} trials")
    print("\n".join(th.format_table(rows)))
    print(f"swept {len(rows)} settings in {time.perf_counter() - t0:.2f} s -> {png}, {csv_path}")
    if args.relog:
        metric = _metric(args, args.run_dir)
        if metric is None:
            raise InputError("--relog needs new thresholds: add --pos-th, --rot-th, --threshold or --discovered-threshold")
        from pbss_viz.mcap_log import write_mcap
        from pbss_viz.rerun_log import save_rrd

        new = load_replay(args.run_dir, metric=metric)
        changed = th.changes(replay.results, new.results)
        rrd = save_rrd(new, out / "rescored.rrd", reporter=_reporter(args))
        mcap = write_mcap(new, out / "rescored.mcap")
        print("changes: " + (", ".join(f"{k} {v}" for k, v in sorted(changed.items())) or "none"))
        print(f"re-labelled run -> {rrd}, {mcap}  (pbss view {rrd})")
        if args.view:
            from pbss_viz.view import serve

            _exit_on_sigterm()
            with serve(rrd, web_port=args.port) as server:
                _open(server.url, args)
                _wait(None, server.proc)
    return 0


def _select_candidates(replay: Any, spec: str) -> list[Any]:
    from pbss_viz.replay import select_trials

    trials = select_trials(replay.trials, spec)
    ids = list(dict.fromkeys(t.candidate.id for t in trials))
    by_id = {c.id: c for c in replay.candidates}
    return [by_id[i] for i in ids]


def cmd_interactive(args: argparse.Namespace) -> int:
    from pbss_viz.replay import load_replay

    replay = load_replay(args.run_dir, metric=_metric(args, args.run_dir))
    cands = _select_candidates(replay, args.candidates)
    return _interactive(replay.scene, replay.config.trial, replay.metric, cands, args,
                        backend=replay.config.physics_backend)


def _interactive(scene: Any, trial_cfg: Any, metric: Any, candidates: Sequence[Any], args: argparse.Namespace, *,
                 on_candidate: Any = None, backend: str = "mujoco") -> int:
    from pbss_viz.interactive import start_session

    _exit_on_sigterm()
    if args.wait_timeout is not None and not args.wait_timeout >= 0:
        raise InputError(f"--wait-timeout must be >= 0 seconds, got {args.wait_timeout}")
    wait = 0.0 if args.no_wait else (math.inf if args.wait_timeout is None else args.wait_timeout)
    session, hub = start_session(scene, trial_cfg, metric, candidates, port=args.port,
                                 start_paused=args.start_paused, speed=args.speed, wait_for_viewer=wait,
                                 backend=backend)

    def report(rec: dict[str, Any]) -> None:
        score = "" if rec["score"] is None else f" {rec['score']:.3f}"
        print(f"{rec['id']} g{rec['gravity_id']}: {rec['outcome']}{score}", flush=True)

    session.on_trial = report
    session.on_candidate = on_candidate
    try:
        print(f"interactive: {len(candidates)} candidates; controls and live view at", flush=True)
        _open(hub.url, args)
        if wait > 0:
            limit = "" if math.isinf(wait) else f" (at most {wait:g} s)"
            print(f"waiting for a browser to connect{limit}; --no-wait starts at once", flush=True)
        session.run(linger=0.0 if args.exit_when_done else math.inf)
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
    finally:
        hub.close()
    return 0


# -- pbss run ---------------------------------------------------------------------------------------


def add_run_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("inspector")
    g.add_argument("--rerun", type=Path, default=None, metavar="PATH", help="log the run to a rerun .rrd (default: none)")
    g.add_argument("--rerun-connect", default=None, metavar="URL",
                   help="stream the run to a live rerun viewer, e.g. the URL `pbss view --live` prints (default: none)")
    g.add_argument("--mcap", type=Path, default=None, metavar="PATH", help="log the run to MCAP, Foxglove schemas (default: none)")
    g.add_argument("--video", action="store_true", help="render one clip per trial into OUT/videos/ after the run (default: off)")
    g.add_argument("--video-trials", default="all", help="which trials --video renders, as `pbss video --trials` (default: all)")
    _add_interactive_args(p, in_run=True)


class VideoObserver:
    """``pbss run --video``: after the run, one clip per selected trial, with ``pbss video``'s renderer."""

    def __init__(self, spec: str = "all", *, quiet: bool = False) -> None:
        self.spec = spec
        self.quiet = quiet

    def on_start(self, *a: Any) -> None:
        return

    def on_trial(self, *a: Any) -> None:
        return

    def on_end(self, summary: Any) -> None:
        argv = ["video", str(summary.out), "--trials", self.spec, "--per-trial", str(Path(summary.out) / "videos")]
        argv += ["--quiet"] if self.quiet else []
        if _needs_gl_child():  # mujoco is loaded without an offscreen backend: render in a child
            rc = _gl_subprocess(argv)
            if rc in (130, 143):  # stopped by Ctrl-C or SIGTERM: the child said what it kept
                raise SystemExit(rc)
            if rc:
                raise InputError(f"--video: rendering the clips failed (exit {rc}); see the message above")
            return
        from pbss_engine.cli.progress import TerminalReporter
        from pbss_viz.render import RenderConfig
        from pbss_viz.replay import load_replay, select_trials

        t0 = time.perf_counter()
        replay = load_replay(summary.out)
        trials = select_trials(replay.trials, self.spec)
        if not trials:
            raise InputError(f"no {self.spec} trials in {summary.out}: choose another --trials")
        _clip_per_trial(replay, trials, Path(summary.out) / "videos", cfg=RenderConfig(),
                        reporter=TerminalReporter(enabled=not self.quiet), t0=t0)


def describe_outputs(args: argparse.Namespace, out: Path) -> list[tuple[str, str]]:
    """``pbss run``'s inspector outputs, as (label, where) for the summary it prints."""
    rows = []
    if getattr(args, "rerun", None):
        rows.append(("rerun", str(args.rerun)))
    if getattr(args, "rerun_connect", None):
        rows.append(("rerun", f"streamed to {args.rerun_connect}"))
    if getattr(args, "mcap", None):
        rows.append(("mcap", str(args.mcap)))
    if getattr(args, "video", False) and (Path(out) / "videos").is_dir():
        rows.append(("clips", f"{Path(out) / 'videos'}/"))
    return rows


def make_observer(args: argparse.Namespace, cfg: Any, reporter: Any = None) -> Any:
    """The observers ``pbss run``'s inspector flags ask for; ``reporter``: where they tell their
    progress (writing the recording, rendering the clips)."""
    obs: list[Any] = []
    if getattr(args, "rerun", None):
        from pbss_viz.rerun_log import RerunObserver

        obs.append(RerunObserver(args.rerun, reporter=reporter))
    if getattr(args, "rerun_connect", None):
        from pbss_viz.rerun_log import RerunObserver

        obs.append(RerunObserver(args.rerun_connect, reporter=reporter))
    if getattr(args, "mcap", None):
        from pbss_viz.mcap_log import McapObserver

        obs.append(McapObserver(args.mcap))
    if getattr(args, "video", False):
        from pbss_viz.replay import select_trials  # noqa: F401 - fail early if the viz extra is broken

        obs.append(VideoObserver(args.video_trials, quiet=getattr(args, "quiet", False)))
    if not obs:
        return None
    from pbss_engine.orchestration.run_folder import FanoutObserver

    return obs[0] if len(obs) == 1 else FanoutObserver(obs)


def run_interactive(args: argparse.Namespace, cfg: Any) -> int:
    """``pbss run OBJECT --mode interactive``: sample the object's candidates, run them live, and
    save the run folder ``pbss run`` writes (``--out``): every candidate whose trials all ran to
    their end, with its trajectories, results and dataset. Skipped candidates are not saved; each
    finished candidate is kept as a resumable part at once, so an interrupted session loses none
    (the same command resumes it; ``--force`` starts over)."""
    from pbss_engine.cli.output import describe_object
    from pbss_engine.orchestration.run_folder import (
        RunFolder,
        default_out,
        load_inputs,
        prepare,
        score_candidates,
    )
    from pbss_engine.trials.scene import load_scene

    t_start = time.perf_counter()
    out = Path(getattr(args, "out", None) or cfg.out or default_out(cfg))
    inputs = load_inputs(cfg)  # bad input fails here, before --force touches anything
    print(describe_object(inputs[1]), flush=True)
    reporter = _reporter(args)
    folder = RunFolder(out, cfg, force=bool(getattr(args, "force", False)))
    prep = prepare(cfg, cache_dir=getattr(args, "cache", None), inputs=inputs, reporter=reporter)
    scene = load_scene(prep.scene_xml)
    trajectories = folder.start(prep)  # the candidates an interrupted session finished
    done = {t.candidate_id for t in trajectories}
    resumed = len(done)
    todo = [c for c in prep.candidates if c.id not in done]
    observer = make_observer(args, cfg, reporter)
    if observer is not None:
        observer.on_start(scene, list(prep.candidates), cfg)

    def keep(candidate: Any, trajs: list[Any]) -> None:
        if candidate.id in done:  # run again after a jump back: the first run is kept
            return
        done.add(candidate.id)
        folder.save_part(trajs)
        trajectories.extend(trajs)
        if observer is not None:
            observer.on_trial(candidate, trajs, score_candidates([candidate], trajs, cfg.metric)[0])

    t_sim = time.perf_counter()
    rc = 0
    if todo:
        rc = _interactive(scene, cfg.trial, cfg.metric, todo, args, on_candidate=keep, backend=cfg.physics_backend)
    summary, _ = folder.finish(prep, trajectories, simulation_s=time.perf_counter() - t_sim, workers=1,
                               resumed=resumed, t_start=t_start, reporter=reporter)
    if observer is not None:
        observer.on_end(summary)
    print(f"saved {len(done)} of {len(prep.candidates)} candidates ({summary.trials} trials; skipped ones are not "
          f"saved) -> {out}", flush=True)
    return rc
