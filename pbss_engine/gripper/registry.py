"""Parallel-jaw grippers in the PBSS convention: registry, measurement and import.

Convention (the paper's standardisation): a body ``g_ref``; with the fingers closed the midpoint of
the pads is at its origin; +Z points from the fingertips to the palm; the fingers close along ±Y.
One actuator ``finger_actuator`` with control 0–255 (0 = fully open, 255 = fully closed) and a
vertical slide joint ``lift`` driven by ``lift_actuator`` (0–0.10 m).

A gripper comes from the built-in registry (``franka_hand``, ``robotiq_2f85``), from a user's MJCF
path, or from MuJoCo Menagerie (``menagerie:<robot>[/<entry>]``); imports are standardised by
:func:`standardise_mjcf`.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from grippers import GRIPPER_DIR
from pbss_engine.errors import GripperError
from pbss_engine.sim.settle import settle
from pbss_engine.transforms import Pose, mat_to_quat

FINGER_ACTUATOR = "finger_actuator"
LIFT_ACTUATOR = "lift_actuator"
LIFT_JOINT = "lift"
G_REF = "g_ref"
LIFT_RANGE = (0.0, 0.10)
CTRL_OPEN = 0.0
CTRL_CLOSED = 255.0


@dataclass(frozen=True)
class HandGeometry:
    """The hand as GPD sees it, measured from the gripper's collision geoms in ``g_ref``.

    All lengths in metres. ``palm_z`` is the palm face; ``tip_z_*`` the lowest fingertip point.
    """

    finger_width: float  # finger thickness along the closing axis (Y)
    hand_depth: float  # fingertip to palm along Z, fingers open
    hand_height: float  # finger extent along X
    max_opening: float  # inner distance between the fingers, fully open
    min_opening: float  # inner distance between the fingers, fully closed
    palm_z: float
    tip_z_open: float
    tip_z_closed: float
    pad_z: tuple[float, float]  # pad extent along Z with the fingers closed
    palm_half_extent: tuple[float, float]  # palm half sizes along X and Y
    pad_half_width: float  # the pads' half extent along X

    @property
    def outer_diameter(self) -> float:
        return self.max_opening + 2.0 * self.finger_width


@dataclass(frozen=True)
class Gripper:
    """A standardised gripper: its MJCF text and what PBSS measured from it."""

    name: str
    description: str
    source: str
    force_n: float  # grasping force pressed by each finger [N]
    geometry: HandGeometry
    mjcf: str  # standardised, self-contained MJCF (absolute asset paths)

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.mjcf.encode()).hexdigest()[:16]

    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the gripper (attach a fresh one to every scene)."""
        return mujoco.MjSpec.from_string(self.mjcf)


DESCRIPTION_TEXT = "pbss_description"  # custom text of a gripper MJCF: one line saying what it is


GRIPPERS_ENV = "PBSS_GRIPPERS"  # more registry folders (os.pathsep-separated), after grippers/


def gripper_dirs() -> list[Path]:
    """The registry's folders: ``grippers/``, then each folder of ``$PBSS_GRIPPERS``."""
    extra = [Path(p) for p in os.environ.get(GRIPPERS_ENV, "").split(os.pathsep) if p]
    for d in extra:
        if not d.is_dir():
            raise GripperError(f"${GRIPPERS_ENV} names '{d}', which is not a folder: give folders of gripper MJCF "
                               f"files, separated by '{os.pathsep}'")
    return [GRIPPER_DIR, *extra]


def _registry() -> dict[str, Path]:
    """Registry name -> MJCF file; a user folder's file may not take a built-in's name."""
    found: dict[str, Path] = {}
    for d in gripper_dirs():
        for p in sorted(d.glob("*.xml")):
            if p.stem in found:
                raise GripperError(f"gripper '{p.stem}' is in two registry folders ({found[p.stem]} and {p}): "
                                   f"rename one of the files (its stem is the gripper's name)")
            found[p.stem] = p
    return found


def gripper_names() -> list[str]:
    """The registry's grippers: every MJCF file in ``grippers/`` (and the folders of
    ``$PBSS_GRIPPERS``), by file stem (a new gripper is one file there, with its description as
    custom text ``pbss_description`` and its grip force as the finger actuator's ``forcerange``)."""
    return sorted(_registry())


def is_mjcf_path(name: str) -> bool:
    """Whether a gripper name is an MJCF path (not a registry or ``menagerie:`` name)."""
    return not name.startswith("menagerie:") and (name.lower().endswith(".xml") or os.sep in name or "/" in name)


def _unknown_gripper(name: str) -> GripperError:
    import difflib

    near = difflib.get_close_matches(name, gripper_names(), n=1, cutoff=0.6)
    hint = f"did you mean '{near[0]}'? " if near else ""
    return GripperError(
        f"unknown gripper '{name}': {hint}choose one of {', '.join(gripper_names())}, "
        "a path to a gripper MJCF (.xml), or menagerie:<robot> (mujoco-menagerie)"
    )


def load_gripper(name: str, *, finger_actuator: str | None = None) -> Gripper:
    """A gripper by registry name, MJCF path, or ``menagerie:<robot>[/<entry>]``."""
    registry = _registry()
    if name in registry:
        return _builtin(name, registry[name])
    if name.startswith("menagerie:"):
        return _from_menagerie(name[len("menagerie:") :], finger_actuator=finger_actuator)
    if is_mjcf_path(name):
        path = Path(name)
        if not path.exists():
            raise GripperError(f"gripper MJCF '{name}' does not exist: give a path to an MJCF file "
                               f"or one of {', '.join(gripper_names())}")
        if not path.is_file():
            raise GripperError(f"gripper MJCF '{name}' is not a file: give a path to an MJCF (.xml) file")
        return import_mjcf(path, finger_actuator=finger_actuator)
    raise _unknown_gripper(name)


def import_mjcf(path: Path, *, finger_actuator: str | None = None, name: str | None = None) -> Gripper:
    """Import a user's parallel-jaw gripper MJCF and standardise it."""
    _check_readable(path)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        spec.compile()
    except Exception as e:  # mujoco raises ValueError with its own message
        raise GripperError(f"cannot load gripper MJCF '{path}': {_one_line(e)}: fix the file") from None
    if _is_standard(spec) and finger_actuator in (None, FINGER_ACTUATOR):  # already in the convention
        force = _actuator_force_estimate(spec)
        return _measured(name or Path(path).stem, f"loaded from {path}", str(path), path.read_text(), force)
    try:
        xml = standardise_mjcf(spec, finger_actuator=finger_actuator)
        force = _actuator_force_estimate(mujoco.MjSpec.from_string(xml))
        return _measured(name or Path(path).stem, f"imported from {path}", str(path), xml, force)
    except GripperError as e:
        raise GripperError(f"gripper MJCF '{path}': {e}") from None
    except Exception as e:  # a model MuJoCo compiles but that is no usable parallel-jaw gripper
        raise GripperError(
            f"cannot standardise gripper MJCF '{path}' ({type(e).__name__}: {_one_line(e)}): it must be a "
            "parallel-jaw gripper whose finger actuator moves two fingers' collision geoms towards each other"
        ) from None


def _one_line(e: BaseException) -> str:
    """An exception's message on one line (MuJoCo puts the XML line number on a second one)."""
    text = " ".join(ln.strip() for ln in str(e).splitlines() if ln.strip())
    return text[:400] if text else type(e).__name__


def _check_readable(path: Path) -> None:
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise GripperError(f"cannot read gripper MJCF '{path}' ({e.strerror or e}): check its permissions") from None


def _from_menagerie(ref: str, *, finger_actuator: str | None) -> Gripper:
    """Menagerie via the ``mujoco-menagerie`` package (downloads on demand when online).

    Offline, point ``MENAGERIE_ROOT`` at a local checkout of mujoco_menagerie.
    """
    robot, _, entry = ref.partition("/")
    try:
        import mujoco_menagerie as mm  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        root = os.environ.get("MENAGERIE_ROOT")
        if not root:
            raise GripperError(
                "menagerie grippers need the 'mujoco-menagerie' package (pip install mujoco-menagerie) "
                "or MENAGERIE_ROOT pointing at a local mujoco_menagerie checkout"
            ) from None
        folder = Path(root) / robot
        xmls = [folder / f"{entry}.xml"] if entry else sorted(folder.glob("*.xml"))
        xmls = [x for x in xmls if x.is_file() and x.name != "scene.xml"]
        if not xmls:
            raise GripperError(f"no MJCF for '{ref}' under MENAGERIE_ROOT={root}") from None
        return import_mjcf(xmls[0], finger_actuator=finger_actuator, name=f"menagerie:{ref}")
    try:
        r = mm.get(robot)
        default = r.default_model
        path = r.xml(entry or default)
    except Exception as e:
        raise GripperError(
            f"menagerie gripper '{ref}' is unavailable ({e}); offline, set MENAGERIE_ROOT to a local "
            "mujoco_menagerie checkout"
        ) from None
    return import_mjcf(Path(path), finger_actuator=finger_actuator, name=f"menagerie:{ref}")


# ---------------------------------------------------------------------------------------------
# Measurement


def _settle(model: mujoco.MjModel, ctrl: float, steps: int = 600) -> mujoco.MjData:
    """Run the gripper alone, without gravity, at a fixed finger control."""
    return settle(model, actuator=model.actuator(FINGER_ACTUATOR).id, ctrl=ctrl, steps=steps)


def _collision_geoms(m: mujoco.MjModel) -> list[int]:
    return [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]


def _geom_corners(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> np.ndarray:
    """(8, 3) corners of the geom's bounding box, in world coordinates."""
    c = m.geom_aabb[g, :3]
    h = m.geom_aabb[g, 3:]
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    local = c + signs * h
    r = d.geom_xmat[g].reshape(3, 3)
    return np.asarray(local @ r.T + d.geom_xpos[g])


def _finger_groups(m: mujoco.MjModel, d_open: mujoco.MjData, d_closed: mujoco.MjData) -> tuple[list[int], list[int], list[int]]:
    """(left, right, palm) collision geoms, split by how they move between open and closed."""
    left: list[int] = []
    right: list[int] = []
    palm: list[int] = []
    for g in _collision_geoms(m):
        dy = d_open.geom_xpos[g, 1] - d_closed.geom_xpos[g, 1]
        if abs(dy) > 1e-3:
            (left if dy > 0 else right).append(g)
        else:
            palm.append(g)
    return left, right, palm


def measure_hand(model: mujoco.MjModel) -> HandGeometry:
    """Measure GPD's hand parameters from a standardised gripper model (lift at 0)."""
    d_open = _settle(model, CTRL_OPEN)
    d_closed = _settle(model, CTRL_CLOSED)
    left, right, palm = _finger_groups(model, d_open, d_closed)
    if not left or not right:
        raise GripperError("the gripper's fingers do not move along ±Y: is it standardised?")

    def corners(d: mujoco.MjData, gs: list[int]) -> np.ndarray:
        return np.concatenate([_geom_corners(model, d, g) for g in gs])

    lpads, rpads = _pad_geoms(model, d_closed, left), _pad_geoms(model, d_closed, right)
    pads = lpads + rpads
    pz = corners(d_closed, pads)[:, 2]
    max_opening = float(corners(d_open, lpads)[:, 1].min() - corners(d_open, rpads)[:, 1].max())
    min_opening = max(0.0, float(corners(d_closed, lpads)[:, 1].min() - corners(d_closed, rpads)[:, 1].max()))
    # the fingers as the sampler sees them: what hangs below the top of the pads
    z_top = float(pz.max())
    lo = corners(d_open, left)
    ro = corners(d_open, right)
    lo_low, ro_low = lo[lo[:, 2] <= z_top + 1e-3], ro[ro[:, 2] <= z_top + 1e-3]
    finger_width = float(max(np.ptp(lo_low[:, 1]), np.ptp(ro_low[:, 1])))
    hand_height = float(max(np.ptp(lo_low[:, 0]), np.ptp(ro_low[:, 0])))
    if palm:
        pc = corners(d_open, palm)
        palm_z = float(pc[:, 2].min())
        palm_half = (float(np.abs(pc[:, 0]).max()), float(np.abs(pc[:, 1]).max()))
    else:
        palm_z = float(max(lo[:, 2].max(), ro[:, 2].max()))
        palm_half = (hand_height / 2.0, max_opening / 2.0 + finger_width)
    tip_open = float(min(lo[:, 2].min(), ro[:, 2].min()))
    tip_closed = float(min(corners(d_closed, left)[:, 2].min(), corners(d_closed, right)[:, 2].min()))
    return HandGeometry(
        finger_width=finger_width,
        hand_depth=palm_z - tip_open,
        hand_height=hand_height,
        max_opening=max_opening,
        min_opening=min_opening,
        palm_z=palm_z,
        tip_z_open=tip_open,
        tip_z_closed=tip_closed,
        pad_z=(float(pz.min()), float(pz.max())),
        palm_half_extent=palm_half,
        pad_half_width=float(np.abs(corners(d_closed, pads)[:, 0]).max()),
    )


def _pad_geoms(m: mujoco.MjModel, d: mujoco.MjData, side: list[int]) -> list[int]:
    """The innermost geoms of one finger (within 1.5 mm of its inner face): the pads."""
    inner = [float(np.abs(_geom_corners(m, d, g)[:, 1]).min()) for g in side]
    best = min(inner)
    return [g for g, v in zip(side, inner, strict=True) if v <= best + 1.5e-3]


def pad_midpoint(model: mujoco.MjModel, ctrl: float = CTRL_CLOSED) -> np.ndarray:
    """World position of the midpoint between the pads' centres at a finger control."""
    d_open, d_closed = _settle(model, CTRL_OPEN), _settle(model, CTRL_CLOSED)
    left, right, _ = _finger_groups(model, d_open, d_closed)
    lpads, rpads = _pad_geoms(model, d_closed, left), _pad_geoms(model, d_closed, right)
    d = _settle(model, ctrl)
    lp = d.geom_xpos[lpads].mean(axis=0)
    rp = d.geom_xpos[rpads].mean(axis=0)
    return np.asarray((lp + rp) / 2.0)


def _builtin(name: str, path: Path) -> Gripper:
    """A gripper of a registry folder: everything PBSS needs to know about it is in its file."""
    xml = path.read_text()
    spec = mujoco.MjSpec.from_string(xml)
    _check_standard(spec, str(path))
    texts = {t.name: t.data for t in spec.texts}
    description = texts.get(DESCRIPTION_TEXT, "").strip()
    force_n = _actuator_force_estimate(spec)
    if not description or not np.isfinite(force_n):
        missing = [what for what, bad in (
            (f'<custom><text name="{DESCRIPTION_TEXT}" data="..."/></custom>', not description),
            (f"a forcerange on actuator '{FINGER_ACTUATOR}' (twice the per-finger force [N])",
             not np.isfinite(force_n))) if bad]
        raise GripperError(f"registry gripper '{path}' lacks {' and '.join(missing)}: add it as in "
                           "grippers/franka_hand.xml")
    return _measured(name, description, str(path), xml, force_n)


def _measured(name: str, description: str, source: str, xml: str, force_n: float) -> Gripper:
    spec = mujoco.MjSpec.from_string(xml)
    _check_standard(spec, source)
    model = spec.compile()
    return Gripper(
        name=name,
        description=description,
        source=source,
        force_n=force_n,
        geometry=measure_hand(model),
        mjcf=xml,
    )


def _is_standard(spec: mujoco.MjSpec) -> bool:
    """Whether an MJCF already follows the PBSS convention (a built-in file, or one PBSS wrote)."""
    return all(x is not None for x in (spec.body(G_REF), spec.actuator(FINGER_ACTUATOR),
                                        spec.actuator(LIFT_ACTUATOR), spec.joint(LIFT_JOINT)))


def _check_standard(spec: mujoco.MjSpec, source: str) -> None:
    missing = [
        what
        for what, ok in (
            (f"body '{G_REF}'", spec.body(G_REF) is not None),
            (f"actuator '{FINGER_ACTUATOR}'", spec.actuator(FINGER_ACTUATOR) is not None),
            (f"actuator '{LIFT_ACTUATOR}'", spec.actuator(LIFT_ACTUATOR) is not None),
            (f"joint '{LIFT_JOINT}'", spec.joint(LIFT_JOINT) is not None),
        )
        if not ok
    ]
    if missing:
        raise GripperError(
            f"gripper '{source}' is not standardised: missing {', '.join(missing)}; add them as in "
            "grippers/franka_hand.xml, or give the raw MJCF's path so that PBSS standardises it"
        )


def _actuator_force_estimate(spec: mujoco.MjSpec) -> float:
    """Per-finger force of a gripper: half its finger actuator's force limit (nan without one)."""
    act = spec.actuator(FINGER_ACTUATOR)
    fr = np.asarray(act.forcerange, float)
    if act.forcelimited == mujoco.mjtLimited.mjLIMITED_FALSE or not np.any(fr):
        return float("nan")
    return float(np.abs(fr).max() * 0.5)


# ---------------------------------------------------------------------------------------------
# Import / standardisation


def _pick_actuator(model: mujoco.MjModel, requested: str | None) -> int:
    names = [model.actuator(i).name for i in range(model.nu)]
    if model.nu == 0:
        raise GripperError(
            "the model has no actuator: add one that drives the fingers, e.g. "
            "<actuator><position name=\"finger_actuator\" joint=\"...\" ctrlrange=\"...\"/></actuator>"
        )
    if requested is not None:
        if requested not in names:
            raise GripperError(f"actuator '{requested}' not found: the model has {', '.join(map(repr, names))}")
        return names.index(requested)
    if model.nu == 1:
        return 0
    hits = [i for i, n in enumerate(names) if any(k in n.lower() for k in ("finger", "grip"))]
    if len(hits) == 1:
        return hits[0]
    raise GripperError(
        f"cannot tell which of its actuators ({', '.join(map(repr, names))}) drives the fingers: "
        "name the finger actuator so that only it contains 'finger' or 'grip' "
        "(or, from Python, call load_gripper(path, finger_actuator=NAME))"
    )


def _settle_raw(model: mujoco.MjModel, act: int, ctrl: float, steps: int = 1500) -> mujoco.MjData:
    return settle(model, actuator=act, ctrl=ctrl, steps=steps)


def standardise_mjcf(spec: mujoco.MjSpec, *, finger_actuator: str | None = None) -> str:
    """Re-orient an arbitrary parallel-jaw gripper into the PBSS convention; returns MJCF text.

    Measures the model itself: the closing axis is the principal direction along which the
    finger geoms move between the actuator's two control limits; the approach axis points from
    the palm's geoms to the fingers'; the origin is the pad midpoint with the fingers closed.
    The finger actuator is renamed ``finger_actuator`` and remapped to 0 (open) … 255 (closed);
    a ``lift`` slide joint and ``lift_actuator`` are added; every body gets gravity compensation.
    """
    model = spec.compile()
    act = _pick_actuator(model, finger_actuator)
    lo, hi = model.actuator_ctrlrange[act] if model.actuator_ctrllimited[act] else (0.0, 255.0)
    d_lo, d_hi = _settle_raw(model, act, lo), _settle_raw(model, act, hi)
    coll = _collision_geoms(model)
    disp = d_hi.geom_xpos[coll] - d_lo.geom_xpos[coll]
    moving = np.linalg.norm(disp, axis=1) > 1e-3
    if moving.sum() < 2:
        raise GripperError(
            f"the finger actuator '{model.actuator(act).name}' moves {int(moving.sum())} collision geoms, "
            "not two fingers: give the fingers collision geoms (contype/conaffinity) and check the actuator's joint"
        )
    mv = np.array(coll)[moving]
    _, v = np.linalg.eigh(disp[moving].T @ disp[moving])
    axis = v[:, -1]
    spread_lo = np.ptp(d_lo.geom_xpos[mv] @ axis)
    spread_hi = np.ptp(d_hi.geom_xpos[mv] @ axis)
    hi_is_closed = spread_hi < spread_lo
    d_closed, d_open = (d_hi, d_lo) if hi_is_closed else (d_lo, d_hi)
    # orient +Y towards the finger that moves to +axis when opening
    open_disp = (d_open.geom_xpos[mv] - d_closed.geom_xpos[mv]) @ axis
    left = mv[open_disp > 0]
    right = mv[open_disp <= 0]
    if len(left) == 0 or len(right) == 0:
        raise GripperError("the gripper does not look like a parallel jaw: both fingers move the same way")
    y_axis = axis
    palm_geoms = np.array(coll)[~moving]
    fingers_c = d_closed.geom_xpos[mv].mean(axis=0)
    palm_c = d_closed.geom_xpos[palm_geoms].mean(axis=0) if len(palm_geoms) else d_closed.xpos[1]
    z_axis = palm_c - fingers_c
    z_axis -= y_axis * (z_axis @ y_axis)
    z_axis /= np.linalg.norm(z_axis)
    x_axis = np.cross(y_axis, z_axis)

    def pads(gs: np.ndarray) -> np.ndarray:
        inner = np.array([np.abs((_geom_corners(model, d_closed, g) - fingers_c) @ y_axis).min() for g in gs])
        return gs[inner <= inner.min() + 1.5e-3]

    lp = d_closed.geom_xpos[pads(left)].mean(axis=0)
    rp = d_closed.geom_xpos[pads(right)].mean(axis=0)
    origin = (lp + rp) / 2.0
    rot = np.stack([x_axis, y_axis, z_axis], axis=1)  # columns: g_ref axes in the model's world
    gref_in_world = Pose.from_arrays(origin, mat_to_quat(rot))
    world_in_gref = gref_in_world.inverse()

    out = mujoco.MjSpec()
    out.compiler.degree = False
    out.copy_during_attach = True
    out.option.integrator = spec.option.integrator
    out.option.cone = spec.option.cone
    out.option.impratio = spec.option.impratio
    g_ref = out.worldbody.add_body(name=G_REF)
    g_ref.gravcomp = 1.0
    g_ref.add_joint(
        name=LIFT_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], range=list(LIFT_RANGE),
        damping=20.0, armature=0.5,
    )
    g_ref.add_site(name="pad_center", size=[0.002, 0, 0], group=4)
    frame = g_ref.add_frame(pos=list(world_in_gref.pos), quat=list(world_in_gref.quat))
    _absolute_asset_paths(spec)
    for body in list(spec.worldbody.bodies):
        frame.attach_body(body, "hand/", "")
    for b in out.bodies:
        b.gravcomp = 1.0
    a = out.actuator("hand/" + model.actuator(act).name)
    a.name = FINGER_ACTUATOR
    _remap_ctrl(a, lo, hi, hi_is_closed)
    out.add_actuator(
        name=LIFT_ACTUATOR, target=LIFT_JOINT, trntype=mujoco.mjtTrn.mjTRN_JOINT,
        ctrlrange=list(LIFT_RANGE), ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        gainprm=[3000.0] + [0.0] * 9, biasprm=[0.0, -3000.0, -150.0] + [0.0] * 7,
        biastype=mujoco.mjtBias.mjBIAS_AFFINE,
    )
    for other in list(out.actuators):
        if other.name not in (FINGER_ACTUATOR, LIFT_ACTUATOR):
            out.delete(other)
    out.compile()
    return str(out.to_xml())


def _absolute_asset_paths(spec: mujoco.MjSpec) -> None:
    base = Path(spec.modelfiledir)
    meshdir = base / spec.meshdir if spec.meshdir else base
    texdir = base / spec.texturedir if spec.texturedir else base
    for mesh in spec.meshes:
        if mesh.file and not Path(mesh.file).is_absolute():
            mesh.file = str((meshdir / mesh.file).resolve())
    for tex in spec.textures:
        if tex.file and not Path(tex.file).is_absolute():
            tex.file = str((texdir / tex.file).resolve())
    spec.meshdir = ""
    spec.texturedir = ""


def _remap_ctrl(a: mujoco.MjsActuator, lo: float, hi: float, hi_is_closed: bool) -> None:
    """Rewrite an affine actuator so that ctrl 0…255 means open…closed.

    The original force is g·u + b0 + b1·L + b2·L̇ with u in [lo, hi]; substituting
    u = lo + (hi − lo)·c/255 (or its reverse) keeps every intermediate command.
    """
    if a.gaintype != mujoco.mjtGain.mjGAIN_FIXED:
        raise GripperError(f"finger actuator '{a.name}' has a non-fixed gain: cannot remap its control")
    g = float(a.gainprm[0])
    start, stop = (lo, hi) if hi_is_closed else (hi, lo)
    scale = (stop - start) / 255.0
    gain = list(a.gainprm)
    bias = list(a.biasprm)
    gain[0] = g * scale
    bias[0] = bias[0] + g * start
    a.gainprm = gain
    a.biasprm = bias
    a.ctrlrange = [CTRL_OPEN, CTRL_CLOSED]
    a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
