"""A geometric pre-filter: candidates predicted to fail, set aside before any physics.

For each candidate the object's surface (a seeded sample of the mesh, with face normals) is put
in ``g_ref``; the points inside a pad's footprint (``|x| ≤ pad_half_width``, ``z`` in ``pad_z``)
nearest to that pad along the closing axis Y, within ``contact_tol``, are where it will touch
(outer grasps: the extremes along ±Y; inner: the walls nearest the centre). From them:

- ``spread`` [m]: the smaller pad's RMS distance of its contact points from their centroid in
  the pad plane (XZ) — a pad touching a point or an edge has no lever against turning;
- ``pivot``: the torque of the object's weight about the closing axis through the contacts'
  centroid (worst gravity direction), over the friction-limited torque of both pads
  (``2 · force · (torsional + friction · spread)``).

A candidate is rejected when ``spread < min_spread`` or (with ``max_pivot`` > 0) ``pivot > max_pivot``. Rejections are
predicted failures, not simulated ones: a run records them (``prefiltered.json``, run.json's
``prefilter`` section, and ``grasps.h5`` rows of kind ``prefiltered``, label 0), and
``pbss validate prefiltered.json`` simulates them when the prediction itself is in question.
Measured against full physics in docs/benchmarks.md ("Pre-filter"): on EGAD's G-level objects
``min_spread`` 1 mm sets aside 2.7 % of the valid grasps to lower the bad + fall share from 35.4 %
to 33.5 % — far from the goal of halving it, so the pre-filter is off by default.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh

from pbss_engine.errors import ConfigError

if TYPE_CHECKING:
    from pbss_engine.gripper.registry import HandGeometry
    from pbss_engine.sampling import Candidate


@dataclass(frozen=True)
class PrefilterConfig:
    """Whether and how candidates are screened before physics (lengths in metres)."""

    enabled: bool = False
    # the weight's torque about the closing axis / the pads' friction-limited torque; 0: not used (the
    # default: at any bound that sets bad trials aside it sets aside 4-6 times as many valid ones)
    max_pivot: float = 0.0
    min_spread: float = 0.001  # m: RMS spread of the smaller pad's contact points
    contact_tol: float = 0.001  # m: surface points this close to a pad's first contact touch it
    points: int = 20000  # surface samples of the mesh (seeded: the same candidates give the same answer)

    def __post_init__(self) -> None:
        for name in ("max_pivot", "min_spread", "contact_tol"):
            v = float(getattr(self, name))
            if not (v >= 0.0 and math.isfinite(v)):
                raise ConfigError(f"prefilter.{name} must be a finite number ≥ 0, got {getattr(self, name)}")
        if int(self.points) < 100:
            raise ConfigError(f"prefilter.points must be ≥ 100 surface samples, got {self.points}")

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Screened:
    """What the pre-filter measured of one candidate; ``reason`` is "" when it is kept."""

    candidate_id: str
    pivot: float
    spread: float  # m
    contacts: tuple[int, int]  # surface samples touching the left and the right pad
    reason: str

    @property
    def rejected(self) -> bool:
        return bool(self.reason)


@dataclass(frozen=True)
class ObjectPhysics:
    """What the pivot estimate needs of the object and the gripper."""

    com: tuple[float, float, float]  # centre of mass, mesh frame [m]
    mass: float  # kg
    friction: float  # pad–object sliding friction
    torsional: float  # m: torsional friction (MuJoCo condim 4)
    force: float  # N: each finger's grasping force
    gravity: tuple[tuple[float, float, float], ...]  # directions in g_ref (any length)
    g: float = 9.81  # m/s²


def surface_samples(mesh: trimesh.Trimesh, n: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points on the surface [m, mesh frame] and (n, 3) their outward face normals."""
    pts, face = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(pts, float), np.asarray(mesh.face_normals[face], float)


def _spread(xz: np.ndarray) -> float:
    if len(xz) < 2:
        return 0.0
    return float(np.sqrt(np.mean(np.sum((xz - xz.mean(axis=0)) ** 2, axis=1))))


def screen(candidates: Sequence[Candidate], points: np.ndarray, hand: HandGeometry, phys: ObjectPhysics,
           cfg: PrefilterConfig) -> list[Screened]:
    """Per candidate (in order), its pad contacts, pivot ratio and verdict.

    points: (n, 3) surface samples of the object [m, mesh frame].
    """
    hx = hand.pad_half_width
    z0, z1 = hand.pad_z
    tol = cfg.contact_tol
    gdirs = np.array([np.asarray(g, float) / np.linalg.norm(g) for g in phys.gravity])
    com = np.asarray(phys.com, float)
    capacity_per_m = 2.0 * phys.force  # × (torsional + friction · spread)
    out = []
    for c in candidates:
        m = c.object_in_gripper.as_matrix()
        rot, t = m[:3, :3], m[:3, 3]
        q = points @ rot.T + t
        foot = (np.abs(q[:, 0]) <= hx) & (q[:, 2] >= z0) & (q[:, 2] <= z1)
        y = q[:, 1]
        sides = []
        for side in (-1.0, 1.0):
            if c.mode == "outer":
                sel = foot
                reach = side * y
                first = reach[sel].max() if sel.any() else np.nan
                near = sel & (reach >= first - tol)
            else:
                sel = foot & (side * y > 0.0)
                reach = side * y
                first = reach[sel].min() if sel.any() else np.nan
                near = sel & (reach <= first + tol)
            sides.append(near)
        n_l, n_r = int(sides[0].sum()), int(sides[1].sum())
        if n_l == 0 or n_r == 0:
            out.append(Screened(c.id, math.inf, 0.0, (n_l, n_r), "no pad contact"))
            continue
        spread = min(_spread(q[sides[0]][:, [0, 2]]), _spread(q[sides[1]][:, [0, 2]]))
        centre = 0.5 * (q[sides[0]].mean(axis=0) + q[sides[1]].mean(axis=0))
        arm = rot @ com + t - centre
        torque = phys.mass * phys.g * float(np.max(np.abs(np.cross(arm, gdirs)[:, 1])))
        capacity = capacity_per_m * (phys.torsional + phys.friction * spread)
        pivot = torque / capacity if capacity > 0 else math.inf
        reason = ""
        if cfg.max_pivot > 0 and pivot > cfg.max_pivot:
            reason = f"pivot {pivot:.3g} > {cfg.max_pivot:g}"
        elif spread < cfg.min_spread:
            reason = f"pad spread {spread * 1000:.2f} mm < {cfg.min_spread * 1000:g} mm"
        out.append(Screened(c.id, pivot, spread, (n_l, n_r), reason))
    return out


def reason_kind(reason: str) -> str:
    """A rejection's kind, its reason without the numbers: ``pivot``, ``pad spread``, ``no pad contact``."""
    for kind in ("pivot", "pad spread", "no pad contact"):
        if reason.startswith(kind):
            return kind
    return reason


def object_physics(model: Any, *, friction: float, torsional: float, force: float,
                   gravity: Sequence[Sequence[float]], g: float = 9.81) -> ObjectPhysics:
    """:class:`ObjectPhysics` from a scene's ``MjModel`` (the object body's mass and centre of
    mass, which is in the mesh frame) and the run's friction, force and gravity directions."""
    b = model.body("object").id
    com = model.body_ipos[b]
    return ObjectPhysics(com=(float(com[0]), float(com[1]), float(com[2])), mass=float(model.body_mass[b]),
                         friction=float(friction), torsional=float(torsional), force=float(force),
                         gravity=tuple((float(x[0]), float(x[1]), float(x[2])) for x in gravity), g=float(g))


def split(candidates: Sequence[Candidate], mesh: trimesh.Trimesh, hand: HandGeometry, phys: ObjectPhysics,
          cfg: PrefilterConfig, *, seed: int = 0) -> tuple[list[Candidate], list[tuple[Candidate, str]]]:
    """The candidates to simulate (in order) and the rejected ones with their reasons."""
    points, _ = surface_samples(mesh, cfg.points, seed=seed)
    kept: list[Candidate] = []
    rejected: list[tuple[Candidate, str]] = []
    for c, s in zip(candidates, screen(candidates, points, hand, phys, cfg), strict=True):
        if s.rejected:
            rejected.append((c, s.reason))
        else:
            kept.append(c)
    return kept, rejected
