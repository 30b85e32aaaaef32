"""Extra per-trial metrics: one protocol, one registry, and what a run does with them.

A metric is an object with a ``name``, a ``description``, the ``fields`` it adds to every trial
(each with its unit) and ``compute(trajectory, context)``, a pure function of what the trial
recorded. Enabled with the config option ``metric.extra`` (``--extra-metric NAME``), its values
appear in ``results.json`` (``metrics.<name>.<field>`` of every candidate and gravity direction,
described under ``extra_metrics``), in the app's trials table (one column per field) and in the
exports (``grasps.npz``: ``<name>.<field>``; ``grasps.h5`` and ACRONYM files:
``grasps/qualities/<name>/<field>``; the JSON exports: ``pbss.metrics``). With no extra metric a
run's files are what they were before metrics could be added.

The registry (:mod:`pbss_engine.metric.registry`) finds metrics by name: the built-ins, the
``pbss.metrics`` entry points of the installed packages, and :func:`register_metric`'s.
docs/metrics.md shows a metric written in one file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from pbss_engine.errors import ConfigError

if TYPE_CHECKING:
    from pbss_engine.trials.runner import Trajectory, TrialConfig
    from pbss_engine.trials.scene import PhysicsConfig

# quality groups the grasp files already use (grasps/qualities/pbss, ACRONYM's .../flex)
RESERVED_NAMES = frozenset({"pbss", "flex"})

Values = dict[str, float | None]  # one metric's fields of one trial (None: not defined for it)
TrialMetrics = dict[str, Values]  # every extra metric of one trial, by metric name


@dataclass(frozen=True)
class MetricField:
    """One number a metric adds to every trial: ``name`` (its key), ``unit`` ("" when
    dimensionless) and one line saying what it measures."""

    name: str
    unit: str
    description: str

    def to_json(self) -> dict[str, str]:
        return {"unit": self.unit, "description": self.description}


@dataclass(frozen=True)
class MetricContext:
    """What a metric may know besides the trajectory: the run's trial protocol (phases, record
    interval) and physics (timestep, friction, densities)."""

    trial: TrialConfig
    physics: PhysicsConfig


@runtime_checkable
class Metric(Protocol):
    """An extra per-trial metric. ``compute`` returns one value per field (a float, or None where
    the field is not defined for this trial, e.g. a trial that fell before the hold); it is pure:
    the same trajectory and context give the same values."""

    @property
    def name(self) -> str: ...  # its key in results.json and the files, e.g. "hold_slip"

    @property
    def description(self) -> str: ...  # one line

    @property
    def fields(self) -> tuple[MetricField, ...]: ...

    def compute(self, trajectory: Trajectory, context: MetricContext) -> Mapping[str, float | None]: ...


# -- what a run does with them ------------------------------------------------------------------------


@dataclass(frozen=True)
class MetricColumn:
    """One field of one metric over a file's rows: (n,) float64, NaN where not defined."""

    metric: str
    field: MetricField
    values: np.ndarray


@dataclass(frozen=True)
class MetricSet:
    """The extra metrics a run enabled, resolved, with the context they compute in."""

    metrics: tuple[Metric, ...]
    context: MetricContext

    def compute(self, trajectory: Trajectory) -> TrialMetrics:
        """Every metric of one trial; values are checked (one per field, finite or None).

        The trial is taken as trajectories.npz keeps it (forces in float32), so a metric computed
        during a run and one computed later from the saved run agree bit for bit."""
        trajectory = replace(trajectory, forces=np.asarray(trajectory.forces, np.float32).astype(float))
        out: TrialMetrics = {}
        for m in self.metrics:
            try:
                got = dict(m.compute(trajectory, self.context))
            except Exception as e:  # a metric's own bug, told in one line (the simulated trials are kept)
                raise ConfigError(f"metric '{m.name}' failed on trial {trajectory.candidate_id}/g{trajectory.gravity_id} "
                                  f"({type(e).__name__}: {e}): fix its compute(), then run again (the run resumes) "
                                  "or `pbss rescore --extra-metric`") from None
            names = [f.name for f in m.fields]
            if set(got) != set(names):
                raise ConfigError(f"metric '{m.name}' returned fields {sorted(got)}, but declares {names}: "
                                  "make compute() return exactly its fields")
            vals: Values = {}
            for k in names:
                v = got[k]
                if v is not None:
                    v = float(v)
                    if not math.isfinite(v):
                        v = None  # JSON has no NaN: an undefined value is null
                vals[k] = v
            out[m.name] = vals
        return out

    def describe(self) -> dict[str, Any]:
        """``results.json``'s ``extra_metrics``: per metric its description and fields with units."""
        return {m.name: {"description": m.description, "fields": {f.name: f.to_json() for f in m.fields}}
                for m in self.metrics}

    def columns(self, rows: Sequence[TrialMetrics | None]) -> list[MetricColumn]:
        """Per field, the values of ``rows`` (a file's rows, each a trial's metrics or None)."""
        cols = []
        for m in self.metrics:
            for f in m.fields:
                v = [np.nan if r is None or r.get(m.name, {}).get(f.name) is None else r[m.name][f.name] for r in rows]
                cols.append(MetricColumn(m.name, f, np.array(v, np.float64).reshape(len(rows))))
        return cols


def columns_from_json(extra: Mapping[str, Any], rows: Sequence[Mapping[str, Any] | None]) -> list[MetricColumn]:
    """The columns of ``rows`` (``metrics`` objects read back from results.json, or None) as
    described by results.json's ``extra_metrics`` (no registry needed: a reader of a run does
    not need the package that computed it)."""
    cols = []
    for name, meta in extra.items():
        for fname, f in meta.get("fields", {}).items():
            field = MetricField(fname, str(f.get("unit", "")), str(f.get("description", "")))
            v = [np.nan if r is None or (r.get(name) or {}).get(fname) is None else float(r[name][fname]) for r in rows]
            cols.append(MetricColumn(name, field, np.array(v, np.float64).reshape(len(rows))))
    return cols


def write_h5_qualities(grasps_group: Any, columns: Sequence[MetricColumn]) -> None:
    """ACRONYM's place for a quality: ``grasps/qualities/<metric>/<field>`` (n,) float64, with
    ``unit`` and ``description`` attributes. ``grasps_group``: the file's ``grasps`` group."""
    for c in columns:
        ds = grasps_group.create_dataset(f"qualities/{c.metric}/{c.field.name}", data=c.values)
        ds.attrs["unit"] = c.field.unit
        ds.attrs["description"] = c.field.description


def columns_json(columns: Sequence[MetricColumn]) -> dict[str, Any]:
    """The JSON exports' ``metrics`` key (nothing without columns): per metric and field its unit,
    description and per-row ``values`` (null where not defined)."""
    out: dict[str, dict[str, Any]] = {}
    for c in columns:
        out.setdefault(c.metric, {})[c.field.name] = {
            **c.field.to_json(), "values": [None if not math.isfinite(v) else float(v) for v in c.values]}
    return {"metrics": out} if out else {}


def npz_arrays(columns: Sequence[MetricColumn]) -> dict[str, np.ndarray]:
    """``grasps.npz``'s extra arrays: ``<metric>.<field>`` (n,) float64 per column."""
    return {f"{c.metric}.{c.field.name}": c.values for c in columns}
