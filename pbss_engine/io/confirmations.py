"""``confirmations.json`` + ``confirmations.npz``: the discovered poses of a run tried again.

A discovered grasp becomes a new candidate, id ``<candidate id>d`` at the pose its object settled
into, simulated from a fresh approach (``pipeline.confirm``). These candidates and their trials live
apart from the sampled ones, in a candidates file and a trajectories file of their own, so
everything that reads candidates.json and trajectories.npz is unchanged. Runs from before
confirmation have neither file and read with none.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from pbss_engine.io.candidates import load_candidates, save_candidates
from pbss_engine.io.run_record import ObjectRecord
from pbss_engine.io.trajectories import load_trajectories, save_trajectories
from pbss_engine.sampling import Candidate
from pbss_engine.trials.runner import Trajectory

CONFIRMATIONS_JSON = "confirmations.json"
CONFIRMATIONS_NPZ = "confirmations.npz"


def save_confirmations(out: Path, candidates: Sequence[Candidate], trajectories: Sequence[Trajectory],
                       *, obj: ObjectRecord, gripper: str) -> None:
    """``confirmations.json`` (the confirmation candidates) and
    ``confirmations.npz`` (their trials, in candidate order), in the run folder ``out``."""
    save_candidates(Path(out) / CONFIRMATIONS_JSON, list(candidates), object_path=obj.path, gripper_name=gripper,
                    scale=float(obj.scale))
    order = {c.id: i for i, c in enumerate(candidates)}
    save_trajectories(Path(out) / CONFIRMATIONS_NPZ,
                      sorted(trajectories, key=lambda t: (order.get(t.candidate_id, -1), t.gravity_id)))


def load_confirmations(folder: Path, *, with_qpos: bool = False) -> tuple[list[Candidate], list[Trajectory]]:
    """The confirmation candidates of the run folder ``folder`` and their trials (none for a run
    from before confirmation, or one whose files are not both there)."""
    f = Path(folder)
    if not ((f / CONFIRMATIONS_JSON).is_file() and (f / CONFIRMATIONS_NPZ).is_file()):
        return [], []
    return (list(load_candidates(f / CONFIRMATIONS_JSON).candidates),
            load_trajectories(f / CONFIRMATIONS_NPZ, with_qpos=with_qpos))
