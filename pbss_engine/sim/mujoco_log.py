"""Where MuJoCo writes its log.

MuJoCo's default log handler appends every warning (an unstable simulation: "Nan, Inf or huge value
in QACC") to ``MUJOCO_LOG.TXT`` in the *working folder* of the process, which litters wherever
``pbss`` or the tests were started. Its path is one process-wide setting, ``mjLogConfig.logfile``
(``mujoco.MjLogConfig``, MuJoCo >= 3.4). The ``pbss`` command, its worker processes, its Ray tasks
(which run in the driver's working folder) and the test session point it at ``$PBSS_MUJOCO_LOG``
or, by default, ``<tempdir>/pbss-<uid>/MUJOCO_LOG.TXT``.
Warnings still reach the console as MuJoCo prints them.

This is a process setting the caller chooses (the command line, a worker's initializer), never a
side effect of importing the engine.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

ENV = "PBSS_MUJOCO_LOG"


def default_log_path() -> Path:
    """``$PBSS_MUJOCO_LOG``, else ``<tempdir>/pbss-<uid>/MUJOCO_LOG.TXT``."""
    env = os.environ.get(ENV)
    if env:
        return Path(env)
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"pbss-{uid}" / "MUJOCO_LOG.TXT"


def route_mujoco_log(path: Path | None = None) -> Path:
    """Send MuJoCo's log file to ``path`` (default: :func:`default_log_path`) in this process and in
    the processes it starts (through ``$PBSS_MUJOCO_LOG``); returns the path."""
    import mujoco

    path = Path(path) if path is not None else default_log_path()
    path = path.absolute()
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = mujoco.MjLogConfig.get()
    cfg.logfile = str(path)
    cfg.set()
    os.environ[ENV] = str(path)
    return path
