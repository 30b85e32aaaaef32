"""Robustness: re-run grasps under perturbed physics and count those that still hold.

Each :class:`Perturbation` changes one thing at a time, relative to the run's own settings:
friction × 0.7 (−30 %), mass × 1.5 (+50 %, through the density), the object's pose in the hand
moved by 2 mm and turned by 2° (seeded random directions, one draw per grasp), and a timestep
halved (solref scaled with it, the protocol's step counts doubled so it keeps its duration).
A grasp *holds* under a perturbation when its trials still label it good or discovered (the
worst gravity direction, as in the run); per grasp the worst perturbation counts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pbss_engine.errors import InputError
from pbss_engine.eval.similarity import rotation_distance
from pbss_engine.gripper.registry import Gripper
from pbss_engine.mesh.decompose import DecompositionConfig
from pbss_engine.mesh.load import ObjectMesh
from pbss_engine.metric import MetricConfig
from pbss_engine.orchestration.executors import simulate
from pbss_engine.orchestration.run_folder import score_candidates
from pbss_engine.progress import Reporter, task
from pbss_engine.sampling import Candidate
from pbss_engine.transforms import Pose, axis_angle_quat
from pbss_engine.trials.runner import Trajectory, TrialConfig
from pbss_engine.trials.scene import PhysicsConfig, prepare_scene


@dataclass(frozen=True)
class Perturbation:
    """One change to the physics or the grasp. Scales multiply the run's values."""

    name: str
    friction_scale: float = 1.0
    mass_scale: float = 1.0
    timestep_scale: float = 1.0  # 1 / an integer: 0.5 halves the timestep
    pose_noise_m: float = 0.0  # translation of the object in g_ref [m]
    pose_noise_rad: float = 0.0  # rotation of the object about a random axis [rad]

    def __post_init__(self) -> None:
        if not (self.friction_scale > 0 and self.mass_scale > 0 and 0 < self.timestep_scale <= 1):
            raise InputError(f"perturbation '{self.name}': scales must be positive (timestep scale ≤ 1)")
        k = 1.0 / self.timestep_scale
        if abs(k - round(k)) > 1e-9:
            raise InputError(f"perturbation '{self.name}': timestep_scale must be 1/n for an integer n, got {self.timestep_scale}")


DEFAULT_PERTURBATIONS: tuple[Perturbation, ...] = (
    Perturbation("friction -30%", friction_scale=0.7),
    Perturbation("mass +50%", mass_scale=1.5),
    Perturbation("pose 2 mm / 2 deg", pose_noise_m=0.002, pose_noise_rad=np.deg2rad(2.0)),
    Perturbation("timestep / 2", timestep_scale=0.5),
)


def perturbed_physics(physics: PhysicsConfig, p: Perturbation) -> PhysicsConfig:
    out = physics
    if p.friction_scale != 1.0:
        out = replace(out, friction=min(5.0, physics.object_friction * p.friction_scale))
    if p.mass_scale != 1.0:
        out = replace(out, density=physics.object_density * p.mass_scale)
        if physics.mass is not None:  # a weighed mass wins over the density: scale it instead
            out = replace(out, mass=physics.mass * p.mass_scale)
    if p.timestep_scale != 1.0:
        dt = physics.timestep * p.timestep_scale
        out = replace(out, timestep=dt, solref=(physics.solref[0] * p.timestep_scale, physics.solref[1]))
    return out


def perturbed_trial(trial: TrialConfig, p: Perturbation) -> TrialConfig:
    """The protocol in steps of the perturbed timestep: same durations, same record times."""
    k = round(1.0 / p.timestep_scale)
    if k == 1:
        return trial
    return replace(
        trial,
        close_steps=trial.close_steps * k,
        lift_steps=trial.lift_steps * k,
        hold_steps=trial.hold_steps * k,
        shake_steps=trial.shake_steps * k,
        record_every=trial.record_every * k,
        qpos_every=trial.qpos_every * k,
    )


def noisy_candidate(c: Candidate, p: Perturbation, rng: np.random.Generator) -> Candidate:
    """The candidate with the object moved by exactly ``pose_noise_m`` and turned by
    ``pose_noise_rad`` about g_ref's origin, in random directions drawn from ``rng``."""
    if p.pose_noise_m == 0.0 and p.pose_noise_rad == 0.0:
        return c
    d = rng.normal(size=3)
    axis = rng.normal(size=3)
    noise = Pose.from_arrays(p.pose_noise_m * d / np.linalg.norm(d), axis_angle_quat(axis, p.pose_noise_rad))
    oig = noise @ c.object_in_gripper
    return replace(c, object_in_gripper=oig, gripper_in_object=oig.inverse())


HOLD_M = 0.005  # "still in hand": the object ends within this distance ...
HOLD_RAD = float(np.deg2rad(5.0))  # ... and this rotation of where it was released


def in_hand(t: Trajectory, *, hold_m: float = HOLD_M, hold_rad: float = HOLD_RAD) -> bool:
    """A physical criterion, independent of the metric's thresholds: the object did not fall and
    ended within ``hold_m`` and ``hold_rad`` of its pose in g_ref at the release."""
    if t.fell:
        return False
    dp = float(np.linalg.norm(t.poses[-1, :3] - t.poses[0, :3]))
    angle = float(rotation_distance(t.poses[-1, 3:], t.poses[0, 3:])) * np.pi
    return dp <= hold_m and angle <= hold_rad


@dataclass(frozen=True)
class RobustnessResult:
    """held: (n_perturbations, n_grasps) bool, still labelled good or discovered (worst gravity
    direction); in_hand: the same shape, still physically in the hand (:func:`in_hand`, every
    gravity direction); scores the same shape."""

    grasp_ids: tuple[str, ...]
    perturbations: tuple[str, ...]
    held: np.ndarray
    scores: np.ndarray
    seconds: float
    in_hand: np.ndarray | None = None

    @property
    def in_hand_fraction(self) -> float:
        """Fraction of grasps still in the hand under every perturbation."""
        if self.in_hand is None or not self.grasp_ids:
            return float("nan")
        return float(self.in_hand.all(axis=0).mean())

    @property
    def worst_held(self) -> np.ndarray:
        """(n_grasps,) whether each grasp held under every perturbation."""
        return np.asarray(self.held.all(axis=0)) if self.held.size else np.zeros(len(self.grasp_ids), bool)

    @property
    def fraction(self) -> float:
        return float(self.worst_held.mean()) if self.grasp_ids else float("nan")

    def per_perturbation(self) -> dict[str, float]:
        return {n: float(self.held[i].mean()) if self.grasp_ids else float("nan") for i, n in enumerate(self.perturbations)}


def robustness(
    obj: ObjectMesh,
    gripper: Gripper,
    candidates: Sequence[Candidate],
    *,
    physics: PhysicsConfig,
    decomposition: DecompositionConfig,
    trial: TrialConfig,
    metric: MetricConfig,
    perturbations: Sequence[Perturbation] = DEFAULT_PERTURBATIONS,
    workers: int = 1,
    cache_dir: Path | None = None,
    seed: int = 0,
    reporter: Reporter | None = None,
    engine: str = "mujoco",
) -> RobustnessResult:
    """Re-run ``candidates`` under each perturbation; scenes are cached like a run's.
    ``reporter`` is told the perturbations done; ``engine`` is the physics backend (a run's
    ``physics_backend``: its grasps are re-tried on the engine that labelled them)."""
    import time

    t0 = time.perf_counter()
    n = len(candidates)
    held = np.zeros((len(perturbations), n), bool)
    kept_in_hand = np.zeros((len(perturbations), n), bool)
    scores = np.zeros((len(perturbations), n))
    with task(reporter if n else None, f"robustness: re-running {n} good grasps under each perturbation",
              total=len(perturbations), unit="perturbations") as progress:
        for k, p in enumerate(perturbations):
            if not n:
                break
            progress.update(k, info=p.name)
            _perturbed_run(k, p, obj, gripper, candidates, physics=physics, decomposition=decomposition, trial=trial,
                           metric=metric, workers=workers, cache_dir=cache_dir, seed=seed, engine=engine,
                           out=(held, kept_in_hand, scores))
            progress.update(k + 1, info=p.name)
    return RobustnessResult(tuple(c.id for c in candidates), tuple(p.name for p in perturbations), held, scores,
                            time.perf_counter() - t0, kept_in_hand)


def _perturbed_run(k: int, p: Perturbation, obj: ObjectMesh, gripper: Gripper, candidates: Sequence[Candidate], *,
                   physics: PhysicsConfig, decomposition: DecompositionConfig, trial: TrialConfig,
                   metric: MetricConfig, workers: int, cache_dir: Path | None, seed: int, engine: str,
                   out: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Perturbation ``k`` of :func:`robustness`: its row of ``out`` (held, kept in hand, scores)."""
    held, kept_in_hand, scores = out
    scene = prepare_scene(obj, gripper, physics=perturbed_physics(physics, p), decomposition=decomposition,
                          cache_dir=cache_dir)
    rng = np.random.default_rng([seed, k])
    cands = [noisy_candidate(c, p, rng) for c in candidates]
    trajs = simulate(scene.xml_path, cands, perturbed_trial(trial, p), workers=workers, physics=engine)
    results = {r.candidate_id: r for r in score_candidates(cands, trajs, metric)}
    in_hand_by_id: dict[str, bool] = {}
    for t in trajs:
        in_hand_by_id[t.candidate_id] = in_hand_by_id.get(t.candidate_id, True) and in_hand(t)
    for i, c in enumerate(cands):
        r = results[c.id]
        held[k, i] = r.outcome.kept
        kept_in_hand[k, i] = in_hand_by_id[c.id]
        scores[k, i] = r.score
