"""Trajectories → scores, outcomes and per-trial metrics.

- :mod:`~pbss_engine.metric.movement`: the paper's movement score (Eq. 1–5), outcomes and why a
  trial is not good — what decides the labels.
- :mod:`~pbss_engine.metric.protocol`: the :class:`Metric` protocol — extra
  per-trial numbers (``metric.extra``) that flow into ``results.json``, the app and the exports
  (docs/metrics.md: a metric in one file); :mod:`~pbss_engine.metric.registry` finds them by name.
- :mod:`~pbss_engine.metric.hold`: the built-in ``hold_slip`` metric (slip and grip during the hold).
"""

from pbss_engine.metric.movement import (
    HELD_M,
    HELD_RAD,
    OUTCOME_RANK,
    Explanation,
    MetricConfig,
    Outcome,
    Reason,
    Score,
    combine,
    decided,
    explain,
    movement,
    score_poses,
    worst,
)
from pbss_engine.metric.protocol import Metric, MetricContext, MetricField, MetricSet
from pbss_engine.metric.registry import (
    get_metric,
    metric_names,
    register_metric,
    registered_metrics,
    resolve_metrics,
    unregister_metric,
)

__all__ = [
    "HELD_M",
    "HELD_RAD",
    "OUTCOME_RANK",
    "Explanation",
    "Metric",
    "MetricConfig",
    "MetricContext",
    "MetricField",
    "MetricSet",
    "Outcome",
    "Reason",
    "Score",
    "combine",
    "decided",
    "explain",
    "get_metric",
    "metric_names",
    "movement",
    "register_metric",
    "registered_metrics",
    "resolve_metrics",
    "score_poses",
    "unregister_metric",
    "worst",
]
