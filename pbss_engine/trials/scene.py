"""The MuJoCo scene of one object–gripper pair, built with MjSpec and cached as MJCF.

World layout: the gripper's ``g_ref`` stands vertical (+Z up) at ``PhysicsConfig.gripper_height``
on its ``lift`` joint. The object is a free body whose frame is the mesh file's own frame (after
scaling), made of its convex hulls plus a visual-only mesh. A mocap body ``object_anchor`` and an
active weld ``object_hold`` freeze the object at the candidate pose until a trial frees it. Two
contact sensors report, per finger, the number of contacts with the object and the net force.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np
import trimesh

from pbss_engine.cache import key_lock, manifest_bytes, verify
from pbss_engine.errors import CacheError, ConfigError
from pbss_engine.fileio import atomic_write_bytes, replace_folder, temp_folder_beside
from pbss_engine.gripper.registry import FINGER_ACTUATOR, G_REF, LIFT_ACTUATOR, LIFT_JOINT, Gripper
from pbss_engine.mesh.decompose import (
    Decomposition,
    DecompositionConfig,
    decompose,
    decomposition_fields,
    default_cache_dir,
    effective_decomposition,
)
from pbss_engine.mesh.load import DEFAULT_MATERIAL, MATERIALS, ObjectMesh
from pbss_engine.mesh.mass import mass_properties
from pbss_engine.progress import Reporter, task

GRIPPER_PREFIX = "gripper/"
OBJECT_BODY = "object"
ANCHOR_BODY = "object_anchor"
HOLD_WELD = "object_hold"
SCENE_VERSION = 2  # 2: non-watertight meshes get capped-solid mass properties, physics.mass

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PhysicsConfig:
    """Simulation and contact settings; every field is saved with each run.

    The object's hulls carry contact priority 1, so its friction, solref, solimp and condim
    decide every gripper–object contact: ``friction`` is the pad–object coefficient.

    Contact: elliptic cones (pyramidal cones changed a third of outcomes) with impratio 30 and
    stiff contacts (solref ≈ 2·timestep, solimp 0.99/0.999) so a full-force grip sinks < 0.5 mm
    into a light object instead of ~12 mm with MuJoCo's defaults. impratio 30 (was 10) makes the
    friction constraint harder than the normal one without changing μ: a pinched plate under a
    steady load at 90 % of its Coulomb limit creeps 1.0 mm/s instead of 2.9, and still slips
    above the limit (``benchmarks/bench_creep.py``); a rim pinch now resists 1.1–1.25× the torque
    of a flat pad (2·μ·F·r̄) instead of 0.65–0.72×, at the same torsional coefficient
    (``benchmarks/bench_torsion.py``). Robustness before and after: docs/labels.md ("Contact model").
    """

    timestep: float = 0.002
    integrator: Literal["implicitfast", "Euler", "implicit", "RK4"] = "implicitfast"
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    impratio: float = 30.0
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    condim: int = 4
    torsional_friction: float = 0.003
    # MuJoCo's soft contacts let a marginal grasp creep 0.05-0.1 mm per 0.1 s. noslip iterations
    # remove the creep (~40 % more time per step with 3), but the creep is what tells marginal
    # grasps apart: with 3, the share of "good" grasps that survive the robustness perturbations
    # fell from 95 % to 93 % (benchmarks/calibrate_thresholds.py), so the default is off
    noslip_iterations: int = 0
    material: str = DEFAULT_MATERIAL
    density: float | None = None  # kg/m³; overrides the material's
    mass: float | None = None  # kg: the object's weighed mass (inertia scaled); overrides density × volume
    friction: float | None = None  # pad–object sliding friction; overrides the material's
    gripper_height: float = 0.5  # world z of g_ref with lift = 0 [m]

    def __post_init__(self) -> None:
        if self.material not in MATERIALS:
            raise ConfigError(
                f"unknown material '{self.material}': choose one of {', '.join(sorted(MATERIALS))}"
            )
        if not 1e-4 <= self.timestep <= 0.01:
            raise ConfigError(f"physics.timestep must lie in [0.0001, 0.01] s, got {self.timestep}")
        if self.density is not None and not self.density > 0:
            raise ConfigError(f"physics.density must be positive, got {self.density}")
        if self.mass is not None and not 0 < self.mass < 1000:
            raise ConfigError(f"physics.mass must lie in (0, 1000) kg (--mass, the weighed mass), got {self.mass}")
        if self.friction is not None and not 0 <= self.friction <= 5:
            raise ConfigError(f"physics.friction must lie in [0, 5], got {self.friction}")
        if not 0 <= self.noslip_iterations <= 100:
            raise ConfigError(f"physics.noslip_iterations must lie in [0, 100], got {self.noslip_iterations}")
        if self.condim not in (1, 3, 4, 6):
            raise ConfigError(f"physics.condim must be 1, 3, 4 or 6, got {self.condim}")
        _check_contact(self)

    @property
    def object_density(self) -> float:
        return self.density if self.density is not None else MATERIALS[self.material].density

    @property
    def object_friction(self) -> float:
        return self.friction if self.friction is not None else MATERIALS[self.material].friction


def _check_contact(c: PhysicsConfig) -> None:
    """The contact and placement numbers MuJoCo would otherwise take silently or reject late."""
    if not 0 < c.impratio < np.inf:
        raise ConfigError(f"physics.impratio must be a positive number (MuJoCo's default is 1), got {c.impratio}")
    ref = np.asarray(c.solref, float)
    if len(ref) != 2 or not np.all(np.isfinite(ref)) or not (np.all(ref > 0) or np.all(ref < 0)):
        raise ConfigError(
            f"physics.solref must be two positive numbers (timeconst, dampratio) or two negative ones "
            f"(-stiffness, -damping), got {list(c.solref)}"
        )
    imp = np.asarray(c.solimp, float)
    if len(imp) != 3 or not (0 < imp[0] < 1 and 0 < imp[1] < 1 and 0 < imp[2] < np.inf):
        raise ConfigError(f"physics.solimp must be (dmin, dmax, width) with dmin, dmax in (0, 1) and width > 0, "
                          f"got {list(c.solimp)}")
    if not 0 <= c.torsional_friction < np.inf:
        raise ConfigError(f"physics.torsional_friction must be ≥ 0, got {c.torsional_friction}")
    if not 0 < c.gripper_height < 100:
        raise ConfigError(f"physics.gripper_height must lie in (0, 100) m, got {c.gripper_height}")
    if c.density is not None and not c.density < np.inf:
        raise ConfigError(f"physics.density must be a finite number [kg/m³], got {c.density}")


@dataclass(frozen=True)
class Scene:
    """A compiled scene and the indices a trial needs."""

    model: mujoco.MjModel
    xml_path: str
    cached: bool
    hulls: int
    mass_kg: float
    seconds: float
    decomposition_seconds: float
    decomposition_cached: bool

    @property
    def ids(self) -> SceneIds:
        return SceneIds.of(self.model)


@dataclass(frozen=True)
class SceneIds:
    object_body: int
    object_qpos: int  # address of the object's free joint in qpos (7: pos + quat wxyz)
    object_dof: int
    g_ref_body: int
    finger_actuator: int
    lift_actuator: int
    lift_qpos: int
    hold_weld: int
    anchor_mocap: int
    contact_sensors: tuple[int, int, int]  # sensordata address of left, right, palm (4 each)

    @staticmethod
    def of(m: mujoco.MjModel) -> SceneIds:
        obj = m.body(OBJECT_BODY).id
        jnt = m.body_jntadr[obj]
        anchor = m.body(ANCHOR_BODY).id
        return SceneIds(
            object_body=obj,
            object_qpos=int(m.jnt_qposadr[jnt]),
            object_dof=int(m.jnt_dofadr[jnt]),
            g_ref_body=m.body(GRIPPER_PREFIX + G_REF).id,
            finger_actuator=m.actuator(GRIPPER_PREFIX + FINGER_ACTUATOR).id,
            lift_actuator=m.actuator(GRIPPER_PREFIX + LIFT_ACTUATOR).id,
            lift_qpos=int(m.jnt_qposadr[m.joint(GRIPPER_PREFIX + LIFT_JOINT).id]),
            hold_weld=m.equality(HOLD_WELD).id,
            anchor_mocap=int(m.body_mocapid[anchor]),
            contact_sensors=(
                int(m.sensor_adr[m.sensor("left_contact").id]),
                int(m.sensor_adr[m.sensor("right_contact").id]),
                int(m.sensor_adr[m.sensor("palm_contact").id]),
            ),
        )


def build_scene_spec(
    obj: ObjectMesh,
    hulls: list[tuple[np.ndarray, np.ndarray]],
    gripper: Gripper,
    physics: PhysicsConfig,
    *,
    visual_file: str | None = None,
) -> mujoco.MjSpec:
    """The scene as an MjSpec (not compiled)."""
    spec = mujoco.MjSpec()
    spec.modelname = "pbss_scene"
    spec.compiler.degree = False
    spec.option.timestep = physics.timestep
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{physics.integrator.upper()}")
    spec.option.cone = getattr(mujoco.mjtCone, f"mjCONE_{physics.cone.upper()}")
    spec.option.impratio = physics.impratio
    spec.option.noslip_iterations = physics.noslip_iterations
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.stat.center = [0.0, 0.0, physics.gripper_height]
    spec.stat.extent = 0.3

    spec.worldbody.add_light(name="key", pos=[0.3, -0.3, physics.gripper_height + 0.6], dir=[-0.4, 0.4, -1.0])
    spec.worldbody.add_light(name="fill", pos=[-0.3, 0.3, physics.gripper_height + 0.6], dir=[0.4, -0.4, -1.0])
    spec.add_material(name="object_mat", rgba=[0.85, 0.55, 0.25, 1.0])

    mount = spec.worldbody.add_frame(pos=[0.0, 0.0, physics.gripper_height])
    mount.attach_body(gripper.spec().body(G_REF), GRIPPER_PREFIX, "")

    props = mass_properties(obj, physics.object_density, mass=physics.mass, density_given=physics.density is not None)
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=[0.0, 0.0, physics.gripper_height])
    body.add_freejoint(name="object_free")
    body.explicitinertial = True
    body.mass = props.mass
    body.ipos = list(props.com)
    inertia = np.asarray(props.inertia).reshape(3, 3)
    body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    mu = physics.object_friction
    for i, (v, f) in enumerate(hulls):
        spec.add_mesh(name=f"hull_{i:03d}", uservert=np.asarray(v, float).ravel().tolist(),
                      userface=np.asarray(f, int).ravel().tolist())
        body.add_geom(
            name=f"hull_{i:03d}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"hull_{i:03d}",
            friction=[mu, physics.torsional_friction, 0.0001], condim=physics.condim,
            solref=list(physics.solref), solimp=[*physics.solimp, 0.5, 2.0], group=3,
            rgba=[0.3, 0.6, 0.9, 0.5], density=0.0, priority=1,
        )
    if visual_file is not None:
        spec.add_mesh(name="object_visual", file=visual_file)
        body.add_geom(
            name="object_visual", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="object_visual",
            contype=0, conaffinity=0, group=2, material="object_mat", density=0.0,
        )
    anchor = spec.worldbody.add_body(name=ANCHOR_BODY, mocap=True, pos=[0.0, 0.0, physics.gripper_height])
    anchor.add_site(name="anchor_site", size=[0.002, 0, 0], group=5)
    spec.add_equality(
        name=HOLD_WELD, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
        name1=OBJECT_BODY, name2=ANCHOR_BODY, solref=[0.004, 1.0], solimp=[0.99, 0.999, 0.001, 0.5, 2.0],
        data=_weld_data(),
    )
    for side in ("left", "right"):
        s = spec.add_sensor(name=f"{side}_contact", type=mujoco.mjtSensor.mjSENS_CONTACT)
        s.objtype = mujoco.mjtObj.mjOBJ_BODY
        s.objname = OBJECT_BODY
        s.reftype = mujoco.mjtObj.mjOBJ_XBODY
        s.refname = f"{GRIPPER_PREFIX}{side}_finger"
        s.intprm = [3, 3, 1]  # data = found | force; reduce = netforce; num = 1
    s = spec.add_sensor(name="palm_contact", type=mujoco.mjtSensor.mjSENS_CONTACT)
    s.objtype = mujoco.mjtObj.mjOBJ_BODY
    s.objname = OBJECT_BODY
    s.reftype = mujoco.mjtObj.mjOBJ_BODY
    s.refname = GRIPPER_PREFIX + G_REF
    s.intprm = [3, 3, 1]
    cam = spec.worldbody.add_camera(name="front", pos=[0.32, -0.32, physics.gripper_height + 0.16])
    cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
    cam.targetbody = GRIPPER_PREFIX + G_REF
    return spec


def _weld_data() -> list[float]:
    """Weld data: anchor (3), relative pose pos (3) + quat (4) = identity, torque scale 1."""
    data = np.zeros(mujoco.mjNEQDATA)
    data[6] = 1.0
    data[10] = 1.0
    return data.tolist()


def scene_key(obj: ObjectMesh, decomposition: DecompositionConfig, gripper: Gripper, physics: PhysicsConfig) -> str:
    payload = json.dumps(
        {
            "v": SCENE_VERSION,
            "mesh": obj.digest,
            "scale": obj.scale,
            "decomposition": decomposition_fields(decomposition),
            "gripper": gripper.digest,
            "physics": asdict(physics),
        },
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def prepare_scene(
    obj: ObjectMesh,
    gripper: Gripper,
    *,
    physics: PhysicsConfig | None = None,
    decomposition: DecompositionConfig | None = None,
    cache_dir: Path | None = None,
    reporter: Reporter | None = None,
) -> Scene:
    """Decompose (cached), build and compile the scene; the MJCF is cached per pair.

    The cache entry ``scenes/<key>/`` is checksummed, built in a temporary folder and renamed into
    place under a per-key lock (:mod:`pbss_engine.cache`): a corrupt entry is rebuilt with a warning,
    and a second process preparing the same scene waits and reuses the first one's.
    """
    t0 = time.perf_counter()
    physics = physics or PhysicsConfig()
    decomposition = effective_decomposition(obj, decomposition or DecompositionConfig())
    cache = cache_dir or default_cache_dir()
    root = cache / "scenes"
    key = scene_key(obj, decomposition, gripper, physics)
    folder = root / key
    with key_lock(root / f"{key}.lock"):
        if folder.exists():
            reason = verify(folder / "manifest.json")
            if not reason:
                try:
                    return _cached_scene(folder, t0)
                except (ValueError, KeyError, TypeError) as e:  # a checksummed file that does not load
                    reason = f"unloadable ({type(e).__name__}: {e})"
            log.warning("scene cache entry %s is invalid (%s): rebuilding it", folder, reason)
        dec: Decomposition = decompose(obj, decomposition, cache_dir=cache, reporter=reporter)
        tmp = temp_folder_beside(folder)
        try:
            n = len(dec.hulls)
            with task(reporter, f"building the MuJoCo scene ({n} hull{'s' if n != 1 else ''})"):
                model, meta = _build_scene_files(tmp, obj, dec, gripper, physics)
            replace_folder(tmp, folder)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    xml_path = folder / "scene.xml"
    # what CoACD took for these hulls, as a cached scene reports it (dec.seconds is only this call's)
    return Scene(model, str(xml_path), False, meta["hulls"], meta["mass_kg"], time.perf_counter() - t0,
                 float(meta["decomposition_seconds"]), dec.cached)


def _cached_scene(folder: Path, t0: float) -> Scene:
    xml_path = folder / "scene.xml"
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    meta = json.loads((folder / "scene.json").read_text())
    return Scene(model, str(xml_path), True, int(meta["hulls"]), float(meta["mass_kg"]), time.perf_counter() - t0,
                 float(meta["decomposition_seconds"]), True)


def _build_scene_files(
    folder: Path, obj: ObjectMesh, dec: Decomposition, gripper: Gripper, physics: PhysicsConfig
) -> tuple[mujoco.MjModel, dict[str, Any]]:
    """Write scene.xml, object_visual.stl, scene.json and (last) manifest.json into ``folder``."""
    files: dict[str, bytes] = {"object_visual.stl": trimesh.exchange.stl.export_stl(obj.mesh)}
    atomic_write_bytes(folder / "object_visual.stl", files["object_visual.stl"])
    spec = build_scene_spec(obj, dec.hulls, gripper, physics, visual_file="object_visual.stl")
    spec.modelfiledir = str(folder)
    spec.compile()
    files["scene.xml"] = spec.to_xml().encode()
    atomic_write_bytes(folder / "scene.xml", files["scene.xml"])
    # every run, first or cached, simulates the model read back from the MJCF: to_xml rounds
    # numbers, and a first run must not differ from the runs that reuse the cache
    model = mujoco.MjModel.from_xml_path(str(folder / "scene.xml"))
    meta = {
        "hulls": len(dec.hulls),
        "mass_kg": float(model.body_mass[model.body(OBJECT_BODY).id]),
        "decomposition_seconds": dec.coacd_seconds or dec.seconds,
        "object": obj.path,
        "gripper": gripper.name,
        "scale": obj.scale,
    }
    files["scene.json"] = json.dumps(meta, indent=2).encode()
    atomic_write_bytes(folder / "scene.json", files["scene.json"])
    atomic_write_bytes(folder / "manifest.json", manifest_bytes(files))
    return model, meta


def load_scene(xml_path: str | Path) -> Scene:
    """A cached scene from its MJCF (and the ``scene.json`` beside it).

    A folder with a ``manifest.json`` (every scene PBSS writes now) is checked against it first:
    a changed, truncated or missing file raises :class:`~pbss_engine.errors.CacheError`.
    """
    p = Path(xml_path)
    manifest = p.with_name("manifest.json")
    if manifest.exists():
        reason = verify(manifest)
        if reason:
            raise CacheError(
                f"scene '{p.parent}' is corrupt ({reason}): delete the folder and prepare the scene again "
                "(`pbss prepare`, or re-run with --force)"
            )
    model = mujoco.MjModel.from_xml_path(str(p))
    meta_path = p.with_name("scene.json")
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return Scene(
        model, str(p), True, int(meta.get("hulls", 0)),
        float(model.body_mass[model.body(OBJECT_BODY).id]), 0.0,
        float(meta.get("decomposition_seconds", 0.0)), True,
    )
