"""The sampler's options (:class:`SamplerConfig`), the grasp modes, and the array types its stages share."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, cast, get_args

import numpy as np
from numpy.typing import NDArray

from pbss_engine.errors import ConfigError

GraspMode = Literal["outer", "inner"]
ModeRequest = Literal["outer", "inner", "both"]
GRASP_MODES: tuple[GraspMode, ...] = get_args(GraspMode)
MODE_REQUESTS: tuple[ModeRequest, ...] = get_args(ModeRequest)

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]
I64 = NDArray[np.int64]
Bools = NDArray[np.bool_]


@dataclass(frozen=True)
class SamplerConfig:
    """Options of the candidate sampler; GPD's defaults where GPD has the option. Lengths in metres."""

    num_samples: int = 500  # sample points (local frames) drawn from the voxelised cloud
    num_orientations: int = 8  # hand rotations per sample (outer: −90°…+90° about the curvature axis)
    num_finger_placements: int = 10  # lateral hand positions tried per orientation
    nn_radius: float = 0.01  # neighbourhood of the local frame
    voxel: float = 0.003  # voxel edge of the point cloud; 0 keeps the raw surface samples
    num_points: int = 20000  # surface samples before voxelising
    min_points: int = 6  # points required between the fingers (outer) or on each wall (inner: 1)
    init_bite: float = 0.01  # outer grasps: the fingertips at least this far past the sample
    clearance: float = 0.001  # free space kept around fingers and palm
    grasp_mode: ModeRequest = "both"
    seed: int = 0
    antipodal_deg: float = 20.0  # the pads' first contacts face them on average within this [deg]
    contact_cone_deg: float = 30.0  # ... and most of them lie within this cone [deg]
    contact_tol: float = 0.001  # points this close to the extreme along Y are first contacts
    dedup_pos: float = 0.001  # poses closer than this [m] ...
    dedup_angle_deg: float = 3.0  # ... and this [deg] are one candidate

    def __post_init__(self) -> None:
        _check_config(self)

    def modes(self) -> tuple[GraspMode, ...]:
        return GRASP_MODES if self.grasp_mode == "both" else (cast(GraspMode, self.grasp_mode),)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_json(d: dict[str, Any]) -> SamplerConfig:
        known = {f.name for f in fields(SamplerConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"unknown sampler option(s) {unknown}: valid options are {sorted(known)}")
        return SamplerConfig(**d)


def _check_config(c: SamplerConfig) -> None:
    if c.grasp_mode not in MODE_REQUESTS:
        raise ConfigError(f"sampler.grasp_mode '{c.grasp_mode}' is unknown: choose one of {', '.join(MODE_REQUESTS)}")
    for name in ("num_samples", "num_orientations", "num_finger_placements", "num_points"):
        if int(getattr(c, name)) < 1:
            raise ConfigError(f"sampler.{name} must be ≥ 1, got {getattr(c, name)}")
    positive = ("nn_radius", "dedup_pos", "dedup_angle_deg", "antipodal_deg", "contact_cone_deg",
                "contact_tol")
    for name in positive:
        if not 0.0 < float(getattr(c, name)) < np.inf:
            raise ConfigError(f"sampler.{name} must be > 0, got {getattr(c, name)}")
    for name in ("voxel", "init_bite", "clearance"):
        if not 0.0 <= float(getattr(c, name)) < np.inf:
            raise ConfigError(f"sampler.{name} must be ≥ 0, got {getattr(c, name)}")
    for name, top in (("antipodal_deg", 90.0), ("contact_cone_deg", 90.0), ("dedup_angle_deg", 180.0)):
        if float(getattr(c, name)) > top:
            raise ConfigError(f"sampler.{name} must lie in (0, {top:g}] degrees, got {getattr(c, name)}")
    if c.min_points < 1:
        raise ConfigError(f"sampler.min_points must be ≥ 1, got {c.min_points}")
    if c.seed < 0:
        raise ConfigError(f"sampler.seed must be ≥ 0, got {c.seed}")
