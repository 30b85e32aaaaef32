"""The ``pbss`` command line: the parser, the dispatch and the exit codes.

The engine's commands live in :mod:`pbss_engine.cli.commands` (one module per command: its flags and
its handler over the library's functions); the flags several commands share, the run config they
make and the progress reporter in :mod:`pbss_engine.cli.args` and :mod:`pbss_engine.cli.progress`,
which plugins may import (never this module: it loads them). Library modules hold no argparse.

Engine commands are registered here; the inspector (``pbss_viz``) adds its commands and run options as a
plugin through the ``pbss.plugins`` entry point, so the engine never imports it. A plugin module
may define ``add_commands(subparsers)``, ``add_run_options(parser)``, ``make_observer(args, cfg,
reporter)`` (``reporter``: where its observers show progress), ``describe_outputs(args, out) ->
[(label, where)]`` (what ``pbss run`` lists after a run) and ``run_interactive(args, cfg) -> int``.

Long stages show progress on stderr through :class:`pbss_engine.cli.progress.TerminalReporter`
(``--quiet``: none); the engine itself never prints (see :mod:`pbss_engine.progress`).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable
from importlib.metadata import entry_points
from types import ModuleType
from typing import NoReturn

from pbss_engine import __version__
from pbss_engine.cli.commands import demo, grippers, prepare, rescore, run, sample
from pbss_engine.cli.commands.demo import cmd_demo
from pbss_engine.cli.commands.grippers import cmd_grippers
from pbss_engine.cli.commands.prepare import cmd_prepare
from pbss_engine.cli.commands.rescore import cmd_rescore
from pbss_engine.cli.commands.run import cmd_run
from pbss_engine.cli.commands.sample import cmd_sample
from pbss_engine.cli.output import command_names
from pbss_engine.errors import PbssError

log = logging.getLogger("pbss")

EXIT_ERROR = 2  # bad input: one line naming the problem and the fix
EXIT_INTERNAL = 1  # a bug: one line, the traceback with -v
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
EXIT_TERMINATED = 143  # SIGTERM (128 + SIGTERM)


class Parser(argparse.ArgumentParser):
    """argparse with PBSS's error format: one line ``pbss: error: …`` on stderr, exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_ERROR, f"pbss: error: {did_you_mean(message)} (see {self.prog} --help)\n")


def did_you_mean(message: str) -> str:
    """argparse's "invalid choice: 'runn' (choose from ...)" with the closest choice suggested."""
    import difflib
    import re

    m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)$", message)
    if not m:
        return message
    choices = re.findall(r"'([^']*)'", m.group(2)) or [c.strip() for c in m.group(2).split(",")]
    close = difflib.get_close_matches(m.group(1), choices, n=1, cutoff=0.6)
    if not close:
        return message
    return f"{message[: m.start()]}invalid choice: '{m.group(1)}': did you mean '{close[0]}'?"


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be so that the same clean-up runs."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def _plugins() -> list[ModuleType]:
    mods = []
    for ep in entry_points(group="pbss.plugins"):
        try:
            mods.append(ep.load())
        except ImportError as e:  # the viz extra is not installed: its commands are absent
            log.debug("plugin %s unavailable: %s", ep.name, e)
    return mods


def build_parser(plugins: list[ModuleType]) -> argparse.ArgumentParser:
    parser = Parser(
        prog="pbss",
        description="PBSS: physics-based self-supervised grasp pose detection (sample, validate in MuJoCo, export).",
    )
    parser.add_argument("--version", action="version", version=f"pbss {__version__}",
                        help="print the version and exit")
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log more, and show the traceback of an internal error (default: off)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in (grippers, prepare, sample):
        command.add_command(sub)
    run.add_command(sub, plugins)
    for command in (rescore, demo):
        command.add_command(sub)
    from pbss_engine.cli.commands import batch, evaluate, export, metrics, validate

    for command in (evaluate, batch, validate, export, metrics):  # they set their handler
        command.add_command(sub)
    for plugin in plugins:
        if hasattr(plugin, "add_commands"):
            plugin.add_commands(sub)
    return parser


def _dispatch(args: argparse.Namespace, parser: argparse.ArgumentParser, plugins: list[ModuleType]) -> int:
    """The command's exit code: the engine's own commands by name, the others by the handler they set."""
    builtin: dict[str, Callable[[], int]] = {
        "grippers": lambda: cmd_grippers(args),
        "prepare": lambda: cmd_prepare(args),
        "sample": lambda: cmd_sample(args),
        "run": lambda: cmd_run(args, plugins, command_names(parser)),
        "rescore": lambda: cmd_rescore(args),
        "demo": lambda: cmd_demo(args, command_names(parser)),
    }
    if args.command in builtin:
        return builtin[args.command]()
    handler = getattr(args, "handler", None)
    if handler is not None:
        return int(handler(args))
    parser.error(f"unknown command {args.command}")


def main(argv: list[str] | None = None) -> int:
    """``pbss``: 0 on success, 2 for bad input, 130/143 when interrupted/terminated, 1 for a bug."""
    if sys.platform.startswith("linux"):
        # offscreen rendering (videos, the inspector) needs the backend chosen before mujoco loads
        os.environ.setdefault("MUJOCO_GL", "egl")
    plugins = _plugins()
    parser = build_parser(plugins)
    args = parser.parse_args(argv)
    from pbss_engine.sim.mujoco_log import route_mujoco_log

    route_mujoco_log()  # not MUJOCO_LOG.TXT in the user's working folder
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="pbss: %(message)s")
    if not args.verbose:  # the libraries' own chatter is not for users; PBSS says what matters
        logging.getLogger("trimesh").setLevel(logging.ERROR)
    if args.command is None:
        parser.print_help()
        return EXIT_ERROR
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main else None
    try:
        return _dispatch(args, parser, plugins)
    except PbssError as e:
        print(f"pbss: error: {e}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt as e:
        what, code = ("terminated", EXIT_TERMINATED) if isinstance(e, Terminated) else ("interrupted", EXIT_INTERRUPTED)
        # a command may say what it kept by re-raising the interruption with a message
        kept = str(e) or "finished batches are kept: run the same command again to resume"
        print(f"\npbss: {what}; {kept}", file=sys.stderr)
        return code
    except Exception as e:  # a bug: say so in one line, the traceback only on request
        if args.verbose:
            traceback.print_exc()
        text = " ".join(str(e).split())[:300]
        print(f"pbss: internal error: {type(e).__name__}: {text} (run with -v for the traceback, and please report it)",
              file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
