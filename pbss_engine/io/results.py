"""``results.json``: every candidate's scores per gravity direction, outcome and reason, and the
types it is made of: :class:`CandidateResult` (one candidate scored; its ``to_json`` is the file's
row) and :class:`Confirmation` (a discovered pose tried again). Written by :func:`write_results`,
read back by :func:`read_results`.

A row's explanation is written rounded (``translation_mm``, ``rotation_deg``), so the file reads
back as :class:`SavedResult` rows (what was decided, and each row as written), not as the
CandidateResult objects that made it: re-scoring from the trajectories gives those.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pbss_engine.errors import InputError
from pbss_engine.fileio import atomic_write_bytes
from pbss_engine.io.candidates import parse_mode
from pbss_engine.metric import Explanation, MetricConfig, Outcome, Score
from pbss_engine.metric.protocol import MetricSet, TrialMetrics
from pbss_engine.sampling import GraspMode
from pbss_engine.transforms import Pose

RESULTS_JSON = "results.json"
CONFIRM_SUFFIX = "d"  # a discovered pose's id: the id of the candidate that discovered it + "d"


@dataclass(frozen=True)
class CandidateResult:
    """A candidate's scores per gravity direction and its summary (the worst direction)."""

    candidate_id: str
    mode: GraspMode
    width: float
    object_in_gripper: Pose
    scores: tuple[Score, ...]
    worst: int
    final_pose: Pose  # the worst direction's last recorded pose (the new grasp when discovered)
    unstable: tuple[str, ...] = ()  # per gravity direction, why its simulation went bad ("" if it did not)
    explanations: tuple[Explanation, ...] = ()  # per gravity direction, why it is not good (metric.explain)
    metrics: tuple[TrialMetrics, ...] = ()  # per gravity direction, the extra metrics (metric.extra; () without)

    @property
    def outcome(self) -> Outcome:
        return self.scores[self.worst].outcome

    @property
    def score(self) -> float:
        return self.scores[self.worst].score

    def to_json(self) -> dict[str, Any]:
        """The candidate as ``results.json`` lists it; ``unstable`` keys appear only where a
        simulation went bad (the worst direction's reason at the top, each direction's in
        ``per_gravity``)."""
        reasons = self.unstable or ("",) * len(self.scores)
        out = {
            "id": self.candidate_id,
            "mode": self.mode,
            "width": self.width,
            "object_in_gripper": self.object_in_gripper.to_json(),
            "outcome": self.outcome.value,
            "score": self.score,
            "worst_gravity": self.worst,
            "final_pose": self.final_pose.to_json(),
            "per_gravity": [
                {
                    "gravity_id": i,
                    "score": s.score,
                    "st": s.st,
                    "sr": s.sr,
                    "tm": s.tm,
                    "rm": s.rm,
                    "second_half": s.second_half,
                    "outcome": s.outcome.value,
                    **({"unstable": why} if why else {}),
                    **({"reason": self.explanations[i].to_json()} if self.explanations else {}),
                    **({"metrics": self.metrics[i]} if self.metrics else {}),
                }
                for i, (s, why) in enumerate(zip(self.scores, reasons, strict=True))
            ],
        }
        if self.explanations:
            out["reason"] = self.explanations[self.worst].to_json()
        if self.outcome is Outcome.UNSTABLE:
            out["unstable"] = reasons[self.worst]
        if self.metrics:  # the worst direction's, as the candidate's score is
            out["metrics"] = self.metrics[self.worst]
        return out

    @property
    def reason(self) -> str:
        """Why the worst gravity direction is not good ("" when good, or not explained)."""
        return self.explanations[self.worst].reason.value if self.explanations else ""


def count_outcomes(results: Sequence[CandidateResult]) -> dict[str, int]:
    counts = {o.value: 0 for o in Outcome}
    for r in results:
        counts[r.outcome.value] += 1
    return counts


@dataclass(frozen=True)
class Confirmation:
    """A discovered grasp and its confirmation trial's result (None: the confirmation was not simulated)."""

    discovered_id: str  # the candidate whose trial discovered the pose
    result: CandidateResult | None

    @property
    def confirmed(self) -> bool:
        return self.result is not None and self.result.outcome is Outcome.GOOD

    @property
    def why(self) -> str:
        """"" when confirmed, else why not: "not simulated" or the confirmation's outcome and reason."""
        if self.result is None:
            return "not simulated"
        if self.confirmed:
            return ""
        return f"confirmation {self.result.outcome.value}" + (f" ({self.result.reason})" if self.result.reason else "")


def confirmation_counts(confirmed: dict[str, Confirmation]) -> dict[str, Any]:
    """run.json's ``confirmation``: discovered, confirmed, and the unconfirmed ones by reason."""
    why: dict[str, int] = {}
    for c in confirmed.values():
        if not c.confirmed:
            why[c.why] = why.get(c.why, 0) + 1
    n_ok = sum(c.confirmed for c in confirmed.values())
    return {"discovered": len(confirmed), "confirmed": n_ok, "unconfirmed": len(confirmed) - n_ok,
            "unconfirmed_by_reason": dict(sorted(why.items()))}


def write_results(path: Path, results: Sequence[CandidateResult], metric: MetricConfig,
                  *, confirmed: dict[str, Confirmation] | None = None, extra: MetricSet | None = None) -> None:
    """Write ``results.json`` atomically: every candidate's scores, outcome and reason; a discovered candidate links
    to its confirmation (``confirmation``: id, confirmed, why not, and the confirmation trial's own
    result, whose ``confirms`` names the candidate). ``extra``: the extra metrics the results carry,
    described under ``extra_metrics`` (their values are each candidate's ``metrics``)."""
    from pbss_engine.config import to_jsonable

    rows = []
    for r in results:
        row = r.to_json()
        c = (confirmed or {}).get(r.candidate_id)
        if c is not None:
            row["confirmation"] = {
                "id": r.candidate_id + CONFIRM_SUFFIX, "confirmed": c.confirmed, "why_not": c.why,
                "result": None if c.result is None else {**c.result.to_json(), "confirms": r.candidate_id},
            }
        rows.append(row)
    data: dict[str, Any] = {"metric": to_jsonable(metric), "counts": count_outcomes(results)}
    if extra is not None:
        data["extra_metrics"] = extra.describe()
    if confirmed is not None:
        data["confirmation"] = confirmation_counts(confirmed)
    data["candidates"] = rows
    atomic_write_bytes(Path(path), json.dumps(data, indent=1).encode())


@dataclass(frozen=True)
class ConfirmationLink:
    """A discovered candidate's ``confirmation`` in results.json: the confirmation's id, whether it
    was good, why not ("" when it was), and its own row (None: not simulated)."""

    id: str
    confirmed: bool
    why_not: str
    result: dict[str, Any] | None = field(repr=False)


@dataclass(frozen=True)
class SavedResult:
    """One row of results.json: what was decided for a candidate (the worst gravity direction's
    outcome and score), and ``row``, the row as written (``per_gravity``, ``reason``)."""

    id: str
    mode: GraspMode
    width: float  # m
    object_in_gripper: Pose
    outcome: Outcome
    score: float
    worst_gravity: int
    final_pose: Pose
    reason: str  # "" when good or not explained
    unstable: str  # why the worst direction's simulation went bad ("" when it did not)
    confirmation: ConfirmationLink | None
    row: dict[str, Any] = field(repr=False, compare=False)

    @staticmethod
    def from_json(d: dict[str, Any], *, where: str = "results.json") -> SavedResult:
        link = d.get("confirmation")
        return SavedResult(
            id=str(d["id"]), mode=parse_mode(str(d["mode"]), where=f"candidate '{d['id']}' in {where}"),
            width=float(d["width"]), object_in_gripper=Pose.from_json(d["object_in_gripper"]),
            outcome=Outcome(d["outcome"]), score=float(d["score"]), worst_gravity=int(d.get("worst_gravity", 0)),
            final_pose=Pose.from_json(d["final_pose"]) if "final_pose" in d else Pose.from_json(d["object_in_gripper"]),
            reason=str((d.get("reason") or {}).get("reason", "")), unstable=str(d.get("unstable", "")),
            confirmation=None if not isinstance(link, dict) else ConfirmationLink(
                str(link["id"]), bool(link["confirmed"]), str(link.get("why_not", "")), link.get("result")),
            row=d,
        )


@dataclass(frozen=True)
class ResultsFile:
    """What results.json holds: the thresholds it was scored under, counts per outcome, the
    confirmation counts (None in files from before confirmation), and one row per candidate."""

    metric: MetricConfig
    counts: dict[str, int]
    confirmation: dict[str, Any] | None
    candidates: list[SavedResult]
    extra_metrics: dict[str, Any] | None = None  # the extra metrics the rows carry (write_results' ``extra``)

    @property
    def outcomes(self) -> dict[str, str]:
        """Each candidate's saved outcome by id."""
        return {r.id: r.outcome.value for r in self.candidates}


def read_results(path: Path) -> ResultsFile:
    """results.json read back; InputError naming the file when it is missing or not a results file."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no results at '{p}': is this a finished PBSS run folder?")
    try:
        doc = json.loads(p.read_text())
        return ResultsFile(
            metric=MetricConfig(**doc["metric"]),
            counts={str(k): int(v) for k, v in doc["counts"].items()},
            confirmation=dict(doc["confirmation"]) if isinstance(doc.get("confirmation"), dict) else None,
            candidates=[SavedResult.from_json(c, where=f"'{p}'") for c in doc["candidates"]],
            extra_metrics=dict(doc["extra_metrics"]) if isinstance(doc.get("extra_metrics"), dict) else None,
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(f"'{p}' is not a PBSS results file ({type(e).__name__}: {e})") from None
