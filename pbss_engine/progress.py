"""How a long stage says what it is doing: a small reporter interface the caller provides.

The engine never prints. A stage that can take more than a second or two (compiling the sampler's
kernels, sampling, CoACD, building the scene, simulating, writing files, re-running grasps) takes
an optional ``reporter`` and announces itself through it::

    with task(reporter, "sampling candidates", total=len(samples), unit="samples") as t:
        for k, chunk in enumerate(chunks):
            ...
            t.update(k + 1)

``reporter=None`` (the default everywhere) costs nothing. The ``pbss`` command passes one that
draws a bar on a terminal and prints a line now and then into a log file
(:class:`pbss_engine.cli.progress.TerminalReporter`); a notebook or a service can pass its own.
There is no global reporter: each call gets the one it should use.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from typing import Protocol


class Task(Protocol):
    """One stage in progress."""

    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        """``done`` units of the task's total are finished; ``info``: a short status ("good 3 bad 1");
        ``counts``: the same status as numbers where the stage has them (the simulation's outcome
        counts), for reporters that pass them on rather than show them (ROS action feedback)."""

    def close(self) -> None:
        """The stage ended (called once, also when it failed)."""


class Reporter(Protocol):
    """Where stages announce themselves."""

    def task(self, what: str, *, total: float | None = None, unit: str = "") -> Task:
        """A stage starts: ``what`` it does ("simulating trials"), its ``total`` in ``unit`` when
        known (None: only the elapsed time can be shown)."""

    def note(self, text: str) -> None:
        """A one-off message worth showing (a decision made for the user, a first-run cost)."""


class _NullTask:
    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        return

    def close(self) -> None:
        return


NULL_TASK: Task = _NullTask()


@contextmanager
def task(reporter: Reporter | None, what: str, *, total: float | None = None, unit: str = "") -> Iterator[Task]:
    """``reporter.task(...)`` for the ``with`` block, closed however the block ends; a no-op task
    without a reporter."""
    t = NULL_TASK if reporter is None else reporter.task(what, total=total, unit=unit)
    try:
        yield t
    finally:
        t.close()


def note(reporter: Reporter | None, text: str) -> None:
    if reporter is not None:
        reporter.note(text)


Progress = Callable[[int, int, dict[str, int], float], None]  # done, total, counts, seconds


class _TrialsTask:
    def __init__(self, progress: Progress, total: float | None) -> None:
        import time

        self._progress, self._total, self._clock = progress, total, time.perf_counter
        self._t0 = self._clock()
        self._started = False

    def update(self, done: float, *, info: str = "", counts: Mapping[str, int] | None = None) -> None:
        if not self._started:  # the first update says where the task starts (the trials a resumed run had)
            self._started = True
            return
        self._progress(int(done), int(self._total or 0), dict(counts or {}), self._clock() - self._t0)

    def close(self) -> None:
        return


class ProgressReporter:
    """A reporter that calls ``progress(done, total, counts, seconds)`` after every update of the
    simulation's task (the one counting ``trials``) but its first, which only says where the task
    starts; the other tasks are silent. The callback of :func:`pbss_engine.api.run`, as a reporter."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress

    def task(self, what: str, *, total: float | None = None, unit: str = "") -> Task:
        return _TrialsTask(self.progress, total) if unit == "trials" else NULL_TASK

    def note(self, text: str) -> None:
        return
