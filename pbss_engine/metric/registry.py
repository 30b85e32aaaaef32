"""The metrics a run may enable, by name: the built-ins, every ``pbss.metrics`` entry point of the
installed packages (an object following :class:`~pbss_engine.metric.protocol.Metric`, or a class
making one with no arguments), and what :func:`register_metric` added in this process. An unknown
name is answered with the list of valid ones (``pbss metrics`` prints them).
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from pbss_engine.errors import ConfigError
from pbss_engine.metric.movement import NAME_RE
from pbss_engine.metric.protocol import RESERVED_NAMES, Metric, MetricContext, MetricField, MetricSet

if TYPE_CHECKING:
    from pbss_engine.trials.runner import TrialConfig
    from pbss_engine.trials.scene import PhysicsConfig

ENTRY_POINT_GROUP = "pbss.metrics"


def _builtins() -> dict[str, Metric]:
    from pbss_engine.metric.hold import HoldSlip

    return {m.name: m for m in (HoldSlip(),)}


_ADDED: dict[str, Metric] = {}  # register_metric's, in this process


def _check_metric(m: Any, where: str) -> Metric:
    if isinstance(m, type):
        try:
            m = m()
        except TypeError as e:
            raise ConfigError(f"{where}: the metric class {m.__name__} must be callable with no arguments ({e})") from None
    if not isinstance(m, Metric):
        raise ConfigError(f"{where} is not a PBSS metric: it needs name, description, fields and compute() "
                          "(pbss_engine.metric.Metric, docs/metrics.md)")
    if not isinstance(m.name, str) or not NAME_RE.match(m.name) or m.name in RESERVED_NAMES:
        raise ConfigError(f"{where}: metric name {m.name!r} must be lower-case letters, digits and _ (at most 40, "
                          f"starting with a letter), and not {' or '.join(sorted(RESERVED_NAMES))}")
    fields = tuple(m.fields) if isinstance(m.fields, tuple | list) else ()
    if not fields or not all(isinstance(f, MetricField) and NAME_RE.match(f.name) for f in fields):
        raise ConfigError(f"{where}: metric '{m.name}' needs at least one MetricField, each named in lower-case "
                          "letters, digits and _")
    names = [f.name for f in fields]
    if len(set(names)) != len(names):
        raise ConfigError(f"{where}: metric '{m.name}' names a field twice: {', '.join(names)}")
    return m


def registered_metrics() -> dict[str, Metric]:
    """Every metric a run may enable, by name: built-ins, ``pbss.metrics`` entry points, then
    :func:`register_metric`'s (a later one of the same name replaces an earlier)."""
    out = _builtins()
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            m = _check_metric(ep.load(), f"entry point {ep.name} ({ep.value})")
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"metric entry point {ep.name} ({ep.value}) cannot be loaded ({e}): reinstall the "
                              "package that provides it, or uninstall it") from None
        out[m.name] = m
    out.update(_ADDED)
    return out


def metric_names() -> list[str]:
    return sorted(registered_metrics())


def register_metric(metric: Metric | type) -> Metric:
    """Add a metric (an object following :class:`Metric`, or a class making one with no
    arguments) to this process's registry; returns it. Packages register theirs as a
    ``pbss.metrics`` entry point instead, so every process (and ``pbss`` itself) finds it."""
    m = _check_metric(metric, "register_metric's argument")
    _ADDED[m.name] = m
    return m


def unregister_metric(name: str) -> None:
    """Remove a metric :func:`register_metric` added (a no-op for others)."""
    _ADDED.pop(name, None)


def get_metric(name: str) -> Metric:
    """The registered metric ``name``; a ConfigError naming the valid ones otherwise."""
    known = registered_metrics()
    if name not in known:
        import difflib

        near = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
        hint = f"did you mean '{near[0]}'? " if near else ""
        raise ConfigError(f"unknown metric '{name}' in metric.extra: {hint}choose from {', '.join(sorted(known))} "
                          "(`pbss metrics` lists them; a package adds one as a pbss.metrics entry point)")
    return known[name]


def resolve_metrics(names: Sequence[str], *, trial: TrialConfig, physics: PhysicsConfig) -> MetricSet | None:
    """The metrics ``names`` (``metric.extra``) in the context of a run; None when there are none,
    so that a run without extra metrics writes its files as before."""
    if not names:
        return None
    return MetricSet(tuple(get_metric(n) for n in names), MetricContext(trial=trial, physics=physics))
