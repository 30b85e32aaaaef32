"""``pbss app``: one page over every run under a folder, served on 127.0.0.1.

A Python standard-library threaded HTTP server serves the page (``static/app.html``, ``app.js``,
``app.css`` and a vendored three.js with its licence; no request leaves 127.0.0.1) and a small JSON
API over the run folders (:mod:`pbss_viz.app_data`)::

    GET  /api/runs                              every run and batch dataset (live: polled)
    GET  /api/runs/<run>/trials                 one row per trial (id, outcome, score, …); ?format=columns
    GET  /api/runs/<run>/relabel?pos_th=…&rot_th=…&threshold=…&discovered_threshold=…&w_t=…
                                                counts by outcome and the flipped candidate ids
    GET  /api/runs/<run>/scene                  the run's meshes (once per run)
    GET  /api/runs/<run>/replay?trial=<id>/g<k> one trial's frames, contacts and plots
    GET  /api/compare?a=<run>&b=<run>           counts and the candidates whose outcome differs
    POST /api/runs/<run>/save-config            {metric}: <run>/app/config.json (for --config)
    POST /api/runs/<run>/apply                  {metric}: <run>/rescored/ as `pbss rescore` writes it
    POST /api/runs/<run>/export                 {ids, kind, preset, slow_motion}: a background job
    POST /api/runs/<run>/live                   {ids, speed}: simulate candidates live (starts paused)
    GET  /api/live/<id>, POST /api/live/<id>/control   its latest state; pause, resume, step, skip, jump, speed
    GET  /api/jobs/<id>                         the job's progress and files
    GET  /api/jobs/<id>/files/<name>            a file the job wrote (byte ranges, for <video>)

``<run>`` is the run's path relative to the served folder. Errors are JSON ``{"error": "<one
line>"}`` with 404 (unknown run, trial or file) or 400 (bad value, damaged run); the server keeps
serving. Only paths inside the served folders resolve (``..``, encoded separators, absolute paths
and symlinks leading out are refused). Requests whose ``Host`` is not 127.0.0.1/localhost on the
server's port are refused (DNS rebinding), and the writing endpoints need a JSON body (a
cross-site form cannot send one without a CORS preflight, which is never answered).
"""

from __future__ import annotations

import itertools
import json
import mimetypes
import re
import sys
import threading
import time
import traceback
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from pbss_engine.errors import InputError, PbssError
from pbss_viz.app_data import (
    BadRequest,
    NotFound,
    Roots,
    Runs,
    apply_metric,
    compare,
    metric_from_query,
    save_config,
)

HOST = "127.0.0.1"
STATIC = Path(__file__).with_name("static")
PAGE_FILES = {"app.html", "app.js", "app.css"}
VENDOR_FILES = {"three.module.min.js", "OrbitControls.js", "three.LICENSE"}
_JOB_FILE = re.compile(r"^[A-Za-z0-9_.-]+\.(mp4|png|webm|gif)$")


@dataclass
class Job:
    """A background export: progress (done, total), then the files it wrote, or its error."""

    id: str
    run: str
    out_dir: Path
    done: int = 0
    total: int = 0
    state: str = "running"  # running | done | failed
    error: str | None = None
    files: list[Path] = field(default_factory=list)
    started: float = field(default_factory=time.time)

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "run": self.run, "state": self.state, "done": self.done, "total": self.total,
                "error": self.error, "files": [f"/api/jobs/{self.id}/files/{p.name}" for p in self.files]}


def _export_function() -> Callable[..., list[Path]] | None:
    try:
        from pbss_viz.paper_media import export_media
    except ImportError:  # pragma: no cover - the module ships with pbss_viz
        return None
    return export_media


class App:
    """The app's state behind the HTTP handler: the runs, the export jobs."""

    def __init__(self, folders: list[Path]) -> None:
        self.roots = Roots.of(folders)
        self.runs = Runs(self.roots)
        self.jobs: dict[str, Job] = {}
        self.live: dict[str, Any] = {}  # live sessions (one runs at a time)
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    # -- API ----------------------------------------------------------------------------------

    def get(self, path: str, query: dict[str, str]) -> Any:
        if path == "/api/runs":
            return self.runs.listing.listing()
        if path == "/api/compare":
            a, b = query.get("a"), query.get("b")
            if not a or not b:
                raise BadRequest("compare needs two runs: /api/compare?a=<run>&b=<run>")
            return compare(self._index(a), self._index(b), a, b)
        m = re.fullmatch(r"/api/live/(\d+)", path)
        if m:
            return self._live(m.group(1)).state()
        m = re.fullmatch(r"/api/jobs/(\d+)(?:/files/([^/]+))?", path)
        if m:
            job = self.jobs.get(m.group(1))
            if job is None:
                raise NotFound(f"no export job {m.group(1)}: POST /api/runs/<run>/export starts one")
            return job.to_json()
        run, action = self._split(path)
        if action == "trials":
            idx = self._index(run)
            fmt = query.get("format", "rows")
            if fmt not in ("rows", "columns"):
                raise BadRequest(f"format={fmt!r}: choose rows (the default) or columns")
            self.runs.prefetch(run)
            head = {"run": run, "metric": _metric(idx.metric), "candidates": len(idx.ids),
                    "evaluated": idx.eval_report is not None or idx.survived is not None,
                    "eval": _eval_summary(idx.eval_report), "survivors_known": idx.survived is not None,
                    "gravity": idx.run.config.get("trial", {}).get("gravity"),
                    "source": idx.run.source,
                    "agreement": idx.agreement(idx.candidate_outcomes(idx.relabel(idx.metric))),
                    "agreement_saved": saved_agreement(idx)}
            if fmt == "columns":
                return {**head, "columns": idx.columns()}
            return {**head, "trials": idx.rows()}
        if action == "relabel":
            idx = self._index(run)
            return idx.relabel_summary(metric_from_query(idx.metric, query))
        if action == "scene":
            return self._replay(run).scene_json()
        if action == "replay":
            key = query.get("trial", "")
            mm = re.fullmatch(r"([^/]+)/g(\d+)", key)
            if not mm:
                raise BadRequest(f"trial={key!r} is not a trial key: give <candidate id>/g<gravity id>, e.g. o1a2b3c4d5/g0")
            return self._replay(run).trial(mm.group(1), int(mm.group(2)))
        raise NotFound(f"no API '{path}': see /api/runs, /api/runs/<run>/trials, /relabel, /replay")

    def post(self, path: str, body: dict[str, Any]) -> Any:
        m = re.fullmatch(r"/api/live/(\d+)/control", path)
        if m:
            self._live(m.group(1)).control(body)
            return {"ok": True}
        run, action = self._split(path)
        if action == "live":
            return self._start_live(run, body)
        idx = self._index(run)
        metric = metric_from_query(idx.metric, {k: str(v) for k, v in (body.get("metric") or {}).items()})
        if action == "save-config":
            p = save_config(idx, metric)
            return {"written": str(p), "use": f"pbss run OBJECT --config {p}"}
        if action == "apply":
            return apply_metric(idx, metric)
        if action == "export":
            return self._export(run, idx, body).to_json()
        raise NotFound(f"no API 'POST {path}': save-config, apply or export")

    def _live(self, sid: str) -> Any:
        live = self.live.get(sid)
        if live is None:
            raise NotFound(f"no live session {sid}: POST /api/runs/<run>/live starts one")
        return live

    def _start_live(self, run: str, body: dict[str, Any]) -> Any:
        from pbss_viz.app_live import LiveSession

        ids = body.get("ids")
        if ids is not None and (not isinstance(ids, list) or not all(isinstance(i, str) for i in ids)):
            raise BadRequest("ids must be a list of candidate ids (or null for all)")
        try:
            speed = float(body.get("speed", 1.0))
        except (TypeError, ValueError):
            raise BadRequest("speed must be a number (1 = real time)") from None
        src = self._replay(run)
        with self._lock:
            for old in self.live.values():  # one live session at a time: it takes a core
                old.close()
            sid = str(next(self._ids))
            base = src.index.folder
            k = 1
            while (base.parent / f"{base.name}-live-{k}").exists():
                k += 1
            out = base.parent / f"{base.name}-live-{k}"  # beside the run, inside the served folder
            live = LiveSession(sid, run, src, ids, speed=speed, save_to=out)
            live.save_name = self.roots.name_of(out)
            self.live[sid] = live
        return live.state()

    def close(self) -> None:
        for live in self.live.values():
            live.close()
        for live in self.live.values():  # let each write its run folder's dataset and run.json
            live.join(30)

    def _split(self, path: str) -> tuple[str, str]:
        if not path.startswith("/api/runs/"):
            raise NotFound(f"no API '{path}': see /api/runs")
        rest = path[len("/api/runs/") :]
        if "/" not in rest:
            raise NotFound(f"no API '{path}': use /api/runs/<run>/trials")
        run, action = rest.rsplit("/", 1)
        return run, action

    def _index(self, run: str) -> Any:
        try:
            return self.runs.index(run)
        except NotFound:
            raise
        except InputError as e:
            raise BadRequest(str(e)) from None

    def _replay(self, run: str) -> Any:
        try:
            return self.runs.replay(run)
        except NotFound:
            raise
        except InputError as e:
            raise BadRequest(str(e)) from None

    def _export(self, run: str, idx: Any, body: dict[str, Any]) -> Job:
        fn = _export_function()
        if fn is None:
            raise BadRequest("export needs pbss_viz.paper_media (the paper presets), which this install lacks")
        ids = body.get("ids")
        if ids is not None and (not isinstance(ids, list) or not all(isinstance(i, str) for i in ids)):
            raise BadRequest("ids must be a list of candidate ids (or null for all)")
        known = set(idx.ids)
        missing = [i for i in ids or [] if i not in known]
        if missing:
            raise NotFound(f"no candidate '{missing[0]}' in run '{run}'")
        kind = body.get("kind", "clip")
        if kind not in ("clip", "still"):
            raise BadRequest(f"kind={kind!r}: choose clip or still")
        try:
            slow = float(body.get("slow_motion", 1.0))
        except (TypeError, ValueError):
            raise BadRequest("slow_motion must be a number (1 = real time)") from None
        if not 0.05 <= slow <= 20:
            raise BadRequest(f"slow_motion must lie in [0.05, 20], got {slow}")
        preset = str(body.get("preset", "paper"))
        from pbss_viz.paper_media import get_preset

        get_preset(preset)  # an unknown preset: 400 naming the valid ones
        metric = metric_from_query(idx.metric, {k: str(v) for k, v in (body.get("metric") or {}).items()})
        with self._lock:
            jid = str(next(self._ids))
        job = Job(jid, run, idx.folder / "app" / f"export-{jid}")
        self.jobs[jid] = job

        def progress(done: int, total: int) -> None:
            job.done, job.total = int(done), int(total)

        def work() -> None:
            try:
                job.out_dir.mkdir(parents=True, exist_ok=True)
                job.files = [Path(p) for p in fn(idx.folder, ids, job.out_dir, kind=kind, preset=preset,
                                                 slow_motion=slow, progress=progress, metric=metric)]
                job.state = "done"
            except PbssError as e:
                job.error, job.state = str(e), "failed"
            except Exception as e:  # a bug in the renderer: the job fails, the server keeps serving
                job.error, job.state = f"internal error: {type(e).__name__}: {e}", "failed"
                traceback.print_exc(file=sys.stderr)

        threading.Thread(target=work, name=f"pbss-app-export-{jid}", daemon=True).start()
        return job

    def job_file(self, jid: str, name: str) -> Path:
        job = self.jobs.get(jid)
        if job is None or not _JOB_FILE.match(name):
            raise NotFound(f"no file '{name}' of export job {jid}")
        for p in job.files:
            if p.name == name and p.is_file():
                return p
        raise NotFound(f"no file '{name}' of export job {jid}")


def saved_agreement(idx: Any) -> dict[str, Any] | None:
    """A validated run's ``agreement.json`` as ``pbss validate`` wrote it (at the run's thresholds,
    with each disagreement's reason), without the per-grasp labels the table already carries."""
    if idx.file_labels is None:
        return None
    try:
        a = json.loads((idx.folder / "agreement.json").read_text())
    except (OSError, ValueError):
        return None
    return {k: v for k, v in a.items() if k != "labels"} if isinstance(a, dict) else None


def _metric(m: Any) -> dict[str, float]:
    return {k: float(getattr(m, k)) for k in ("pos_th", "rot_th", "w_t", "w_r", "threshold", "discovered_threshold")}


def _eval_summary(report: dict[str, Any] | None) -> dict[str, Any] | None:
    if not report:
        return None
    rb = report.get("robustness", {}).get("overall", {})
    oc = report.get("off_centring_mm", {}).get("overall", {})
    return {"robustness_fraction": rb.get("fraction"), "robust_grasps": rb.get("grasps"),
            "off_centring_mm_median": oc.get("median"), "off_centring_mm_mean": oc.get("mean")}


class _Handler(BaseHTTPRequestHandler):
    server_version = "pbss-app"
    app: App
    port: int

    def log_message(self, format: str, *args: Any) -> None:  # quiet: one line per error only
        return

    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").strip().lower()
        return host in (f"127.0.0.1:{self.port}", f"localhost:{self.port}")

    def _send(self, status: int, body: bytes, ctype: str, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, json.dumps(obj, separators=(",", ":"), allow_nan=False).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": message.splitlines()[0] if message else HTTPStatus(status).phrase})

    def _route(self, method: str) -> None:
        if not self._host_ok():
            self._error(400, f"requests must name Host 127.0.0.1:{self.port}")
            return
        raw = self.path
        parsed = urllib.parse.urlsplit(raw)
        try:
            path = urllib.parse.unquote(parsed.path, errors="strict")
        except UnicodeDecodeError:
            self._error(400, "the path is not valid UTF-8")
            return
        query = {k: v[-1] for k, v in urllib.parse.parse_qs(parsed.query, keep_blank_values=True).items()}
        try:
            if method == "GET" and not path.startswith("/api/"):
                self._static(path)
                return
            if method == "GET":
                m = re.fullmatch(r"/api/jobs/(\d+)/files/([^/]+)", path)
                if m:
                    self._file(self.app.job_file(m.group(1), m.group(2)))
                    return
                self._json(200, self.app.get(path, query))
                return
            if (self.headers.get("Content-Type") or "").split(";")[0].strip() != "application/json":
                raise BadRequest("POST needs a JSON body (Content-Type: application/json)")
            n = int(self.headers.get("Content-Length") or 0)
            if n > 1_000_000:
                raise BadRequest("request body too large (at most 1 MB)")
            try:
                body = json.loads(self.rfile.read(n) or b"{}")
            except ValueError:
                raise BadRequest("the body is not JSON") from None
            if not isinstance(body, dict):
                raise BadRequest("the body must be a JSON object")
            self._json(200, self.app.post(path, body))
        except NotFound as e:
            self._error(404, str(e))
        except (BadRequest, InputError) as e:
            self._error(400, str(e))
        except PbssError as e:
            self._error(400, str(e))
        except (BrokenPipeError, ConnectionResetError):
            return
        except Exception as e:  # a bug: one line to the page, the traceback to the server's stderr
            traceback.print_exc(file=sys.stderr)
            self._error(500, f"internal error: {type(e).__name__}: {e}")

    def do_GET(self) -> None:
        self._route("GET")

    def do_HEAD(self) -> None:
        self._route("GET")

    def do_POST(self) -> None:
        self._route("POST")

    def _static(self, path: str) -> None:
        if path in ("/", "/index.html"):
            name, folder = "app.html", STATIC
        elif path.startswith("/static/") and path[len("/static/") :] in PAGE_FILES:
            name, folder = path[len("/static/") :], STATIC
        elif path.startswith("/static/vendor/") and path[len("/static/vendor/") :] in VENDOR_FILES:
            name, folder = path[len("/static/vendor/") :], STATIC / "vendor"
        elif path == "/favicon.ico":
            self._send(204, b"", "image/x-icon")
            return
        else:
            raise NotFound(f"no page '{path}'")
        self._file(folder / name)  # names come from the fixed lists above, never from the request

    def _file(self, p: Path) -> None:
        """Serve a file, a byte range of it when asked (``<video>`` seeks), in 1 MiB pieces."""
        ctype = {".js": "text/javascript", ".html": "text/html; charset=utf-8", ".css": "text/css",
                 ".mp4": "video/mp4", ".png": "image/png", ".LICENSE": "text/plain"}.get(
            p.suffix, mimetypes.guess_type(p.name)[0] or "application/octet-stream")
        size = p.stat().st_size
        a, b, status = 0, size - 1, 200
        extra = {"Accept-Ranges": "bytes"}
        rng = self.headers.get("Range")
        m = re.fullmatch(r"bytes=(\d*)-(\d*)", rng.strip()) if rng else None
        if m and (m.group(1) or m.group(2)):
            if m.group(1):
                a = int(m.group(1))
                b = min(int(m.group(2)) if m.group(2) else size - 1, size - 1)
            else:
                a, b = max(0, size - int(m.group(2))), size - 1
            if a > b or a >= size:
                self._send(416, b"", ctype, {"Content-Range": f"bytes */{size}"})
                return
            status = 206
            extra["Content-Range"] = f"bytes {a}-{b}/{size}"
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(b - a + 1))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for k, v in extra.items():
            self.send_header(k, v)
        self.end_headers()
        if self.command == "HEAD":
            return
        with p.open("rb") as f:
            f.seek(a)
            left = b - a + 1
            while left > 0:
                chunk = f.read(min(left, 1 << 20))
                if not chunk:
                    break
                self.wfile.write(chunk)
                left -= len(chunk)


def warm_imports() -> None:
    """Import what the first requests need (the config tree, candidates, scenes, mujoco: trimesh and
    numba make this seconds on a busy machine) before the URL is printed, not on the first click."""
    import mujoco  # noqa: F401

    import pbss_engine.config  # noqa: F401
    import pbss_engine.orchestration.run_folder  # noqa: F401
    import pbss_engine.sampling  # noqa: F401
    import pbss_engine.trials.scene  # noqa: F401
    import pbss_viz.replay  # noqa: F401


class AppServer:
    """The HTTP server in a daemon thread; ``url`` once started. Binds 127.0.0.1 only."""

    def __init__(self, folders: list[Path], *, port: int = 0, host: str = HOST) -> None:
        if host != HOST:
            raise InputError(f"pbss app binds to {HOST} only, got {host}")
        self.app = App(folders)
        warm_imports()
        handler: type[_Handler] = type("Handler", (_Handler,), {"app": self.app, "port": 0})
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as e:
            raise InputError(f"cannot serve on {host}:{port} ({e.strerror}): choose another --port or 0 for a free one") from None
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        handler.port = self.port
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="pbss-app-http", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/"

    def start(self) -> AppServer:
        self._thread.start()
        return self

    def close(self) -> None:
        self.app.close()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5)

    def __enter__(self) -> AppServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
