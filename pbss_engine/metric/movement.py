"""The paper's movement metric (Eq. 1–5) and outcomes: a pure function of a trajectory.

With poses p_i, q_i recorded every ``record_every`` steps from the release:

    tm = mean_i ‖p_i − p_{i−1}‖                St = max(0, 1 − tm / pos_th)
    rm = mean_i (1 − (q_i · q_{i−1})²)          Sr = max(0, 1 − rm / rot_th)
    S  = Wt·St + Wr·Sr,  Wt + Wr = 1

Outcomes: ``unstable`` (the simulation went bad — NaN, a MuJoCo warning, an exploding contact —
so the trial says nothing about the grasp: score 0), ``fall`` (the trial stopped early: score 0),
``good`` (S ≥ threshold), ``discovered`` (not good, but the second half of the recording scores ≥
``discovered_threshold``: the object settled into a new grasp, its final pose), else ``bad``.

Every trial that is not good also says *why* (:func:`explain`, pure as well): ``dropped`` (it fell
with fewer than two fingers still touching), ``pivoted`` (it turned more than ``HELD_RAD`` from its
pose at the release while both fingers touched), ``slid`` (it moved more than ``HELD_M`` while held,
without turning as much), ``crept`` (it stayed within those limits but kept moving too much to
score good), or ``unstable``; with the finger contacts of its last record.

``unstable`` is the worst outcome in the worst-first order: a candidate with any unstable gravity
direction is summarised as unstable, never kept, and shows up in the counts instead of hiding
among the falls.
"""

from __future__ import annotations

import enum
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pbss_engine.errors import ConfigError

NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,39}$")  # a metric's (and its fields') name


def check_extra_names(names: Sequence[str]) -> None:
    """``metric.extra``'s shape (MetricConfig checks it): distinct names; whether they are
    registered is checked when a run resolves them (:func:`~pbss_engine.metric.registry.resolve_metrics`)."""
    bad = [n for n in names if not isinstance(n, str) or not NAME_RE.match(n)]
    if bad:
        raise ConfigError(f"metric.extra names metrics, e.g. [\"hold_slip\"]; {bad[0]!r} is not a metric name")
    if len(set(names)) != len(names):
        raise ConfigError(f"metric.extra lists a metric twice: {', '.join(names)}")


class Outcome(enum.Enum):
    FALL = "fall"
    BAD = "bad"
    GOOD = "good"
    DISCOVERED = "discovered"
    UNSTABLE = "unstable"

    @property
    def kept(self) -> bool:
        """Whether the grasp goes into the dataset."""
        return self in (Outcome.GOOD, Outcome.DISCOVERED)


# worst first: the order in which a candidate's gravity directions are summarised
OUTCOME_RANK = {Outcome.UNSTABLE: -1, Outcome.FALL: 0, Outcome.BAD: 1, Outcome.DISCOVERED: 2, Outcome.GOOD: 3}


@dataclass(frozen=True)
class MetricConfig:
    """Thresholds and weights. Defaults were chosen by measurement (docs/physics.md, "Thresholds")."""

    pos_th: float = 0.001  # m: mean movement per record interval that scores St = 0
    rot_th: float = 0.0001  # mean 1 − (q·q')² per interval that scores Sr = 0 (≈ 1.15° per interval)
    w_t: float = 0.5
    w_r: float = 0.5
    threshold: float = 0.9
    discovered_threshold: float = 0.95
    # extra per-trial metrics by name (pbss_engine.metric.protocol; they never change a label); left
    # out of the saved config while empty, so runs without them write the files they always wrote
    extra: tuple[str, ...] = field(default=(), metadata={"omit_empty": True})

    def __post_init__(self) -> None:
        check_extra_names(self.extra)
        for name in ("pos_th", "rot_th", "w_t", "w_r", "threshold", "discovered_threshold"):
            if not np.isfinite(getattr(self, name)):
                raise ConfigError(f"metric.{name} must be a finite number, got {getattr(self, name)}")
        if not self.pos_th > 0:
            raise ConfigError(f"metric.pos_th must be positive, got {self.pos_th}")
        if not self.rot_th > 0:
            raise ConfigError(f"metric.rot_th must be positive, got {self.rot_th}")
        if self.w_t < 0 or self.w_r < 0 or abs(self.w_t + self.w_r - 1.0) > 1e-9:
            raise ConfigError(f"metric.w_t + metric.w_r must be 1 (both ≥ 0), got {self.w_t} + {self.w_r}")
        if not 0.0 <= self.threshold <= 1.0:
            raise ConfigError(f"metric.threshold must lie in [0, 1], got {self.threshold}")
        if not self.threshold <= self.discovered_threshold <= 1.0:
            raise ConfigError(
                f"metric.discovered_threshold must lie in [threshold, 1] = [{self.threshold}, 1], "
                f"got {self.discovered_threshold}"
            )


@dataclass(frozen=True)
class Score:
    score: float
    st: float
    sr: float
    tm: float  # m
    rm: float
    second_half: float
    outcome: Outcome


class Reason(enum.Enum):
    """Why a trial is not good (``NONE`` for a good one)."""

    NONE = ""
    DROPPED = "dropped"
    PIVOTED = "pivoted"
    SLID = "slid"
    CREPT = "crept"
    UNSTABLE = "unstable"


HELD_M = 0.005  # m: a held object that ends further than this from its release pose slid ...
HELD_RAD = float(np.deg2rad(5.0))  # ... or, turned further than this, pivoted (robustness's in-hand limits)


@dataclass(frozen=True)
class Explanation:
    """What a trial's object did between the release and its last record.

    translation [m] and rotation [rad] from the release pose to the last one (object frame origin,
    in g_ref); contacts_end: contacts of the left finger, right finger and palm at the last record.
    """

    reason: Reason
    translation: float
    rotation: float
    contacts_end: tuple[int, int, int]

    def to_json(self) -> dict[str, Any]:
        return {"reason": self.reason.value, "translation_mm": round(1000.0 * self.translation, 6),
                "rotation_deg": round(float(np.rad2deg(self.rotation)), 6),
                "finger_contacts_end": list(self.contacts_end)}


def explain(poses: np.ndarray, contacts: np.ndarray, outcome: Outcome) -> Explanation:
    """Why a trial of ``outcome`` is not good, from its (n, 7) poses and (n, 3) contact counts.

    Good trials get ``Reason.NONE``; a discovered trial says how it moved before it settled.
    """
    if len(poses):
        translation = float(np.linalg.norm(poses[-1, :3] - poses[0, :3]))
        dot = min(1.0, abs(float(np.dot(poses[-1, 3:7], poses[0, 3:7]))))
        rotation = 2.0 * float(np.arccos(dot))
    else:
        translation = rotation = 0.0
    end = tuple(int(x) for x in contacts[-1]) if len(contacts) else (0, 0, 0)
    held = end[0] > 0 and end[1] > 0
    if outcome is Outcome.GOOD:
        reason = Reason.NONE
    elif outcome is Outcome.UNSTABLE:
        reason = Reason.UNSTABLE
    elif outcome is Outcome.FALL and not held:
        reason = Reason.DROPPED
    elif rotation > HELD_RAD:
        reason = Reason.PIVOTED
    elif translation > HELD_M or outcome is Outcome.FALL:
        reason = Reason.SLID
    else:
        reason = Reason.CREPT
    return Explanation(reason, translation, rotation, end)  # type: ignore[arg-type]


def movement(poses: np.ndarray) -> tuple[float, float]:
    """(tm, rm) of (n, 7) poses; zero movement for fewer than two poses."""
    if len(poses) < 2:
        return 0.0, 0.0
    dp = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
    q = poses[:, 3:7]
    dots = np.sum(q[1:] * q[:-1], axis=1)
    return float(dp.mean()), float(np.mean(1.0 - dots**2))


def combine(tm: float, rm: float, cfg: MetricConfig) -> tuple[float, float, float]:
    st = max(0.0, 1.0 - tm / cfg.pos_th)
    sr = max(0.0, 1.0 - rm / cfg.rot_th)
    return cfg.w_t * st + cfg.w_r * sr, st, sr


def score_poses(poses: np.ndarray, fell: bool, cfg: MetricConfig, *, unstable: bool = False) -> Score:
    """Score one trial's recorded poses (n, 7) under the thresholds in ``cfg``.

    unstable: the simulation went bad (``Trajectory.unstable`` is not empty): outcome unstable.
    """
    tm, rm = movement(poses)
    if unstable:
        return Score(0.0, 0.0, 0.0, tm, rm, 0.0, Outcome.UNSTABLE)
    if fell:
        return Score(0.0, 0.0, 0.0, tm, rm, 0.0, Outcome.FALL)
    s, st, sr = combine(tm, rm, cfg)
    half = poses[(len(poses) - 1) // 2 :]
    s2 = combine(*movement(half), cfg)[0] if len(half) >= 2 else 0.0
    if s >= cfg.threshold:
        outcome = Outcome.GOOD
    elif s2 >= cfg.discovered_threshold:
        outcome = Outcome.DISCOVERED
    else:
        outcome = Outcome.BAD
    return Score(s, st, sr, tm, rm, s2, outcome)


def decided(poses: np.ndarray, nrecord: int, cfg: MetricConfig, *, quiet_from: int) -> np.ndarray:
    """(n,) bool: whether trials that recorded ``poses`` (n, r, 7) so far, of ``nrecord`` records in all,
    need no more simulation to be labelled (``TrialConfig.stop_when_decided``).

    Decided *not kept*: even if every later interval stood still, neither the whole recording nor
    its second half could reach ``threshold`` / ``discovered_threshold`` (later intervals only add
    movement to the means, so this bound is exact; the trial is labelled bad where it might have
    fallen later). Decided *good*: from interval ``quiet_from`` on (the end of the lift's profile;
    the hand's servo trails it by ~5 mm there, so this half is measured, not exact), the score so
    far is good and stays good if every remaining interval moves as much as the last one did. Scoring the cut recording (:func:`score_poses`) gives the
    label; the scores are means over the recorded intervals.
    """
    n, r = poses.shape[:2]
    k = r - 1  # intervals recorded
    total = nrecord - 1
    if k < 1 or k >= total:
        return np.zeros(n, bool)
    dp = np.linalg.norm(np.diff(poses[:, :, :3], axis=1), axis=2)  # (n, k)
    q = poses[:, :, 3:7]
    dr = 1.0 - np.sum(q[:, 1:] * q[:, :-1], axis=2) ** 2

    def score(tm: np.ndarray, rm: np.ndarray) -> np.ndarray:
        return np.asarray(cfg.w_t * np.maximum(0.0, 1.0 - tm / cfg.pos_th) + cfg.w_r * np.maximum(0.0, 1.0 - rm / cfg.rot_th))

    half = total // 2  # score_poses's second half starts at record (nrecord - 1) // 2
    best = score(dp.sum(1) / total, dr.sum(1) / total)
    if k > half:
        best_half = score(dp[:, half:].sum(1) / (total - half), dr[:, half:].sum(1) / (total - half))
    else:
        best_half = np.ones(n)
    lost = (best < cfg.threshold) & (best_half < cfg.discovered_threshold)
    if k < quiet_from:
        return np.asarray(lost)
    rest = total - k
    now = score(dp.mean(1), dr.mean(1))
    later = score((dp.sum(1) + rest * dp[:, -1]) / total, (dr.sum(1) + rest * dr[:, -1]) / total)
    return np.asarray(lost | ((now >= cfg.threshold) & (later >= cfg.threshold)))


def worst(scores: list[Score]) -> int:
    """Index of the worst of a candidate's per-gravity scores (outcome rank, then score)."""
    return min(range(len(scores)), key=lambda i: (OUTCOME_RANK[scores[i].outcome], scores[i].score))
