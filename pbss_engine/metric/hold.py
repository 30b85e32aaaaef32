"""``hold_slip``: how the object slipped in the hand, and how hard the fingers held it, during the hold.

The movement score judges the whole recording from the release (the lift and the hold together);
this metric looks at the hold alone, where the hand stands still at the top of its lift and only
gravity pulls the object out of the grip. From the records of the hold phase (record ``k`` is
``close_steps + k × record_every`` steps into the trial; the hold runs from step
``close_steps + lift_steps`` for ``hold_steps``), with poses of the object in ``g_ref`` (so any
change is motion relative to the fingers):

    slip_mm          ‖p_last − p_first‖                      [mm]
    slip_deg         angle of q_first⁻¹ q_last                [°]
    slip_rate_mm_s   slip_mm / (t_last − t_first)             [mm/s]
    grip_force_n     mean over the records of min(F_left, F_right)  [N]  (the weaker finger)
    held_fraction    share of the records with both fingers touching

All fields are None for a trial with fewer than two records in the hold (it fell or went
unstable before, or the hold is shorter than a record interval): nothing was held to measure.
Computed from the recorded trajectory alone (no simulation), so a saved run can be re-measured.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from pbss_engine.metric.protocol import MetricContext, MetricField

if TYPE_CHECKING:
    from pbss_engine.trials.runner import Trajectory, TrialConfig


def hold_records(trial: TrialConfig) -> tuple[int, int]:
    """Record indices [first, last] of the hold phase (first ≥ the lift's end, last ≤ the hold's)."""
    first = -(-trial.lift_steps // trial.record_every)  # ceil
    last = (trial.lift_steps + trial.hold_steps) // trial.record_every
    return first, last


class HoldSlip:
    name = "hold_slip"
    description = "slip of the object in the hand and grip force during the hold (after the lift)"
    fields = (
        MetricField("slip_mm", "mm", "object translation in g_ref from the first to the last hold record"),
        MetricField("slip_deg", "deg", "object rotation in g_ref from the first to the last hold record"),
        MetricField("slip_rate_mm_s", "mm/s", "slip_mm over the hold's recorded duration"),
        MetricField("grip_force_n", "N", "mean over the hold records of the weaker finger's normal force"),
        MetricField("held_fraction", "", "share of the hold records with both fingers in contact"),
    )

    def compute(self, trajectory: Trajectory, context: MetricContext) -> Mapping[str, float | None]:
        first, last = hold_records(context.trial)
        last = min(last, len(trajectory.poses) - 1)
        if last - first < 1:
            return dict.fromkeys((f.name for f in self.fields), None)
        p = trajectory.poses[first : last + 1]
        slip = float(np.linalg.norm(p[-1, :3] - p[0, :3]))
        dot = min(1.0, abs(float(np.dot(p[-1, 3:7], p[0, 3:7]))))
        duration = float(trajectory.times[last] - trajectory.times[first])
        forces = np.asarray(trajectory.forces[first : last + 1], float)
        contacts = np.asarray(trajectory.contacts[first : last + 1])
        return {
            "slip_mm": 1000.0 * slip,
            "slip_deg": float(np.rad2deg(2.0 * np.arccos(dot))),
            "slip_rate_mm_s": 1000.0 * slip / duration if duration > 0 else None,
            "grip_force_n": float(np.minimum(forces[:, 0], forces[:, 1]).mean()),
            "held_fraction": float(np.mean((contacts[:, 0] > 0) & (contacts[:, 1] > 0))),
        }
