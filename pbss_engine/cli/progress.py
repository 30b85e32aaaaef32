"""The ``pbss`` command's :class:`pbss_engine.progress.Reporter`: progress on stderr.

On a terminal each stage is a `tqdm <https://tqdm.github.io>`_ bar (what, done/total, rate, ETA;
the elapsed time for a stage without a known total, refreshed while a native call such as CoACD
runs). Into a file or a pipe it prints plain lines instead: one when a stage starts, one every
``every`` seconds while it runs, one when it ends. ``--quiet`` turns it off.

tqdm, not rich: a single small pure-Python package with no dependencies of its own, already the
standard bar of the scientific Python stack, and all this needs (rich's layout and markup would
be unused weight in the core install).
"""

from __future__ import annotations

import io
import os
import sys
import threading
import time
from collections.abc import Mapping
from typing import IO, Any

from pbss_engine.progress import NULL_TASK, Task

_TICK_S = 0.5  # terminal refresh while nothing reports (a long native call)


def _columns(stream: IO[str]) -> int:
    """The terminal's width, 0 when it has no size (then tqdm would draw nothing)."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):
        return 0
    return size.columns if size.lines > 0 else 0


def _fmt_s(seconds: float) -> str:
    from tqdm import tqdm

    return str(tqdm.format_interval(max(0.0, seconds)))


class _BarTask:
    def __init__(self, stream: IO[str], what: str, total: float | None, unit: str) -> None:
        from tqdm import tqdm

        self._lock = threading.Lock()
        fmt = None if total else "{desc}: {elapsed}{postfix}"
        sized = _columns(stream) > 0  # a pseudo-terminal without a size (script, some CI runners) reads 0
        self._bar: Any = tqdm(total=total, desc=what, unit=f" {unit}" if unit else "it", file=stream, leave=True,
                              dynamic_ncols=sized, ncols=None if sized else 100, nrows=None if sized else 24,
                              mininterval=0.1,
                              bar_format=fmt, unit_scale=False)
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, daemon=True, name="pbss-progress")
        self._ticker.start()

    def _tick(self) -> None:
        while not self._stop.wait(_TICK_S):
            with self._lock:
                self._bar.refresh()

    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        with self._lock:
            if info:
                self._bar.set_postfix_str(info, refresh=False)
            self._bar.update(done - self._bar.n)

    def close(self) -> None:
        self._stop.set()
        self._ticker.join()
        with self._lock:
            self._bar.close()


class _LineTask:
    def __init__(self, stream: IO[str], what: str, total: float | None, unit: str, every: float) -> None:
        self.stream, self.what, self.total, self.unit, self.every = stream, what, total, unit, every
        self.t0 = self.last = time.monotonic()
        self.done = 0.0
        self.info = ""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._print(f"{what}" + (f" ({_num(total)} {unit})" if total else "") + " ...")
        self._ticker = threading.Thread(target=self._tick, daemon=True, name="pbss-progress")
        self._ticker.start()

    def _print(self, text: str) -> None:
        print(f"pbss: {text}", file=self.stream, flush=True)

    def _status(self) -> str:
        elapsed = time.monotonic() - self.t0
        parts = [self.what]
        if self.total:
            frac = self.done / self.total
            parts.append(f"{_num(self.done)}/{_num(self.total)} {self.unit} ({frac:.0%})")
            if 0 < self.done < self.total:
                parts.append(f"ETA {_fmt_s(elapsed / self.done * (self.total - self.done))}")
        parts.append(f"{_fmt_s(elapsed)} elapsed")
        if self.info:
            parts.append(self.info)
        return ", ".join(parts)

    def _tick(self) -> None:
        while not self._stop.wait(min(1.0, self.every)):
            with self._lock:
                if time.monotonic() - self.last >= self.every:
                    self.last = time.monotonic()
                    self._print(self._status())

    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        with self._lock:
            self.done = done
            self.info = info or self.info

    def close(self) -> None:
        self._stop.set()
        self._ticker.join()
        elapsed = time.monotonic() - self.t0
        count = f"{_num(self.done)} {self.unit} " if self.total and self.unit else ""
        info = f" ({self.info})" if self.info else ""
        self._print(f"{self.what}: done, {count}in {_fmt_s(elapsed)}{info}")


def _num(x: float | None) -> str:
    return "?" if x is None else (f"{int(x)}" if float(x).is_integer() else f"{x:.1f}")


class TerminalReporter:
    """Progress on ``stream`` (default stderr): bars on a terminal, a line every ``every`` seconds
    otherwise, nothing when not ``enabled``."""

    def __init__(self, *, enabled: bool = True, stream: IO[str] | None = None, every: float = 10.0,
                 tty: bool | None = None) -> None:
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.every = every

    def task(self, what: str, *, total: float | None = None, unit: str = "") -> Task:
        if not self.enabled:
            return NULL_TASK
        if self.tty:
            return _BarTask(self.stream, what, total, unit)
        return _LineTask(self.stream, what, total, unit, self.every)

    def note(self, text: str) -> None:
        if self.enabled:
            print(f"pbss: {text}", file=self.stream, flush=True)
