"""Property-based: whatever a user feeds the loaders, only PbssError subclasses escape.

Random configs (nested dicts mixing valid and invalid keys, values and types) go through
``from_dict`` and ``load_config``; random small meshes (NaN, inf, huge, duplicate, collinear and
coplanar points, out-of-range faces) written as OBJ and STL, and random bytes, go through
``load_mesh``; random and broken MJCF text goes through ``load_gripper``. Derandomized, so every
run (and CI) tries the same examples.
"""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from conftest import PARALLEL_JAW_MJCF
from pbss_engine.config import RunConfig, from_dict, load_config
from pbss_engine.errors import PbssError
from pbss_engine.gripper.registry import Gripper, load_gripper
from pbss_engine.mesh.load import BODIES_POLICIES, ObjectMesh, check_fits_gripper, load_mesh

SETTINGS = settings(derandomize=True, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


# -- configs --------------------------------------------------------------------------------------

SECTIONS = {f.name: f.type for f in dataclasses.fields(RunConfig)}
NESTED = {
    name: [g.name for g in dataclasses.fields(getattr(RunConfig(), name))]
    for name in ("sampler", "physics", "decomposition", "trial", "metric")
}
TOP_KEYS = [k for k in SECTIONS if k not in NESTED]

scalars = st.one_of(
    st.none(), st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70), st.integers(min_value=-3, max_value=600),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=-1.0, max_value=2.0),
    st.text(max_size=12), st.sampled_from(["hst", "hmt", "fast", "down", "six", "refuse", "merge", "pla_solid",
                                           "auto", "outer", "franka_hand", "menagerie:x", "a/b.xml", ""]),
)
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                                          max_size=3), max_leaves=8)


@st.composite
def section(draw: st.DrawFn, name: str) -> dict[str, Any]:
    keys = st.sampled_from(NESTED[name]) | st.text(max_size=10)
    return draw(st.dictionaries(keys, values, max_size=4))


@st.composite
def configs(draw: st.DrawFn) -> Any:
    if draw(st.integers(0, 9)) == 0:
        return draw(values)  # not even a dict
    d: dict[str, Any] = draw(st.dictionaries(st.sampled_from(TOP_KEYS) | st.text(max_size=10), values, max_size=5))
    for name in draw(st.lists(st.sampled_from(sorted(NESTED)), max_size=3, unique=True)):
        d[name] = draw(section(name)) if draw(st.integers(0, 5)) else draw(values)
    return d


@SETTINGS
@given(configs())
def test_from_dict_raises_only_pbss_errors(d: Any) -> None:
    try:
        cfg = from_dict(RunConfig, d)
    except PbssError as e:
        event(_kind(e))
        return
    event("valid")
    assert isinstance(cfg, RunConfig)
    assert from_dict(RunConfig, cfg.to_json()) == cfg  # what loads saves and loads back


@SETTINGS
@given(configs(), st.dictionaries(st.sampled_from(["sampler.num_samples", "seed", "trial.gravity", "sampler",
                                                   "metric.w_t", "object", "x.y.z", "physics.solref"]),
                                  values, max_size=2))
def test_load_config_raises_only_pbss_errors(folder: Path, d: Any, overrides: dict[str, Any]) -> None:
    p = folder / "cfg.json"
    p.write_text(json.dumps(d))  # NaN and Infinity written as Python's json does
    try:
        cfg = load_config(p, overrides)
    except PbssError as e:
        event(_kind(e))
        return
    event("valid")
    assert isinstance(cfg, RunConfig)


@SETTINGS
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_load_config_of_random_bytes(folder: Path, data: bytes) -> None:
    p = folder / "random.json"
    p.write_bytes(data)
    try:
        load_config(p)
    except PbssError:
        pass


# -- meshes ---------------------------------------------------------------------------------------

coords = st.one_of(
    st.floats(min_value=-0.1, max_value=0.1), st.floats(min_value=-100.0, max_value=100.0),
    st.sampled_from([0.0, 1.0, -1.0, 1e-9, 1e20, -1e300, float("nan"), float("inf"), float("-inf")]),
)


TETRA = np.array([[0, 0, 0], [0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.04]], float)
TETRA_FACES = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


@st.composite
def vertex_arrays(draw: st.DrawFn) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """Points, and faces that close solids among them (the random faces come on top)."""
    n = draw(st.integers(0, 10))
    v = np.array(draw(st.lists(st.tuples(coords, coords, coords), min_size=n, max_size=n)), float).reshape(-1, 3)
    shape = draw(st.sampled_from(["random", "duplicate", "collinear", "coplanar", *["tetra"] * 3, *["two tetras"] * 2]))
    closed: list[tuple[int, int, int]] = []
    if shape == "duplicate" and len(v):
        v = np.concatenate([v, v[: draw(st.integers(1, len(v)))]])
    elif shape == "collinear":
        t = np.linspace(0.0, 0.05, max(n, 3))
        v = np.stack([t, 2 * t, -t], axis=1)
    elif shape == "coplanar":
        v = np.concatenate([v[:, :2], np.zeros((len(v), 1))], axis=1)
    elif shape in ("tetra", "two tetras"):
        size = draw(st.sampled_from([1.0, 1.0, 6.0, 1000.0, 1e-5]))  # 40 mm; too wide; mm; too small
        solids = [TETRA * size] if shape == "tetra" else [TETRA * size, TETRA * size * draw(st.sampled_from([1.0, 0.05]))
                                                          + 0.1 * size]
        closed = [(a + 4 * k, b + 4 * k, c + 4 * k) for k in range(len(solids)) for a, b, c in TETRA_FACES]
        v = np.concatenate([*solids, v])
    return v, closed


@st.composite
def meshes(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray]:
    v, closed = draw(vertex_arrays())
    n = len(v)
    wild = draw(st.integers(0, 3)) == 0 or n == 0
    idx = st.integers(-2, n + 2) if wild else st.integers(0, n - 1)  # out of range, or in
    f = closed + draw(st.lists(st.tuples(idx, idx, idx), max_size=6 if closed else 12))
    return v, np.array(f, np.int64).reshape(-1, 3)


def _obj(v: np.ndarray, f: np.ndarray) -> bytes:
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    return ("\n".join(lines) + "\n").encode()


def _tri(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    ok = (f >= 0).all(axis=1) & (f < len(v)).all(axis=1)
    return v[f[ok]] if len(v) else np.zeros((0, 3, 3))


def _stl_ascii(v: np.ndarray, f: np.ndarray) -> bytes:
    out = ["solid fuzz"]
    for tri in _tri(v, f):
        out += ["facet normal 0 0 0", "outer loop", *(f"vertex {x!r} {y!r} {z!r}" for x, y, z in tri.tolist()),
                "endloop", "endfacet"]
    return ("\n".join([*out, "endsolid fuzz"]) + "\n").encode()


def _stl_binary(v: np.ndarray, f: np.ndarray, lie: int) -> bytes:
    tris = _tri(v, f)
    with np.errstate(over="ignore"):  # huge coordinates become inf in float32, as an exporter would write them
        body = b"".join(struct.pack("<12fH", 0, 0, 0, *np.asarray(t, np.float32).ravel(), 0) for t in tris)
    return b"\0" * 80 + struct.pack("<I", max(0, len(tris) + lie)) + body  # lie: a wrong triangle count


def _kind(e: PbssError) -> str:
    """An error's message without its specifics: what `--hypothesis-show-statistics` counts."""
    return f"{type(e).__name__}: " + " ".join(w for w in str(e).split()[:6] if not any(c.isdigit() for c in w)
                                               and "/" not in w)


def _try_load(p: Path, scale: float | None, bodies: str, fit: float | None) -> ObjectMesh | None:
    try:
        obj = check_fits_gripper(load_mesh(p, scale=scale, bodies=bodies, fit_opening=fit), 0.08)  # type: ignore[arg-type]
    except PbssError as e:
        event(_kind(e))
        return None
    event("loaded")
    return obj


load_options = st.tuples(st.sampled_from([*[None] * 8, 1.0, 1.0, 0.001, -1.0, float("nan")]),
                         st.sampled_from(BODIES_POLICIES), st.sampled_from([None, 0.08]))


@settings(SETTINGS, max_examples=150)
@given(meshes(), st.sampled_from(["obj", "stl", "stl-binary"]), st.integers(-2, 3), load_options)
def test_load_mesh_raises_only_pbss_errors(folder: Path, mesh: tuple[np.ndarray, np.ndarray], fmt: str, lie: int,
                                           options: tuple[float | None, str, float | None]) -> None:
    v, f = mesh
    data = {"obj": lambda: _obj(v, f), "stl": lambda: _stl_ascii(v, f), "stl-binary": lambda: _stl_binary(v, f, lie)}
    p = folder / f"fuzz.{fmt.split('-', maxsplit=1)[0]}"
    p.write_bytes(data[fmt]())
    obj = _try_load(p, *options)
    if obj is not None:  # what loads is a finite, non-empty solid of a plausible size
        assert np.isfinite(obj.mesh.vertices).all() and len(obj.mesh.faces) > 0
        assert 0.0 < obj.extents.max() <= 2.0


@settings(SETTINGS, max_examples=100)
@given(st.binary(max_size=300), st.sampled_from([".obj", ".stl", ".ply", ".off", ".glb"]), load_options)
def test_load_mesh_of_random_bytes(folder: Path, data: bytes, suffix: str,
                                   options: tuple[float | None, str, float | None]) -> None:
    p = folder / f"noise{suffix}"
    p.write_bytes(data)
    _try_load(p, *options)


# -- gripper MJCF ---------------------------------------------------------------------------------

HAND = PARALLEL_JAW_MJCF.replace(
    "<!--actuators-->", '<actuator><position name="fingers" tendon="split" ctrlrange="0 0.04" kp="200"/></actuator>'
)
PIECES = ["<", ">", "/>", '"', "=", "<body>", "</body>", '<geom size="0"/>', '<joint type="hinge"/>',
          '<geom type="mesh" mesh="nope"/>', '<include file="nope.xml"/>', "nan", "-1", "0", "<actuator/>",
          '<motor joint="left"/>', "&", "<!--", "\x00", "\u00e9"]


# whole-model edits that keep the XML valid but break the gripper
EDITS = [
    ('<actuator><position name="fingers" tendon="split" ctrlrange="0 0.04" kp="200"/></actuator>', ""),
    ('kp="200"', 'kp="0"'), ('kp="200"', 'kp="-50"'), ('ctrlrange="0 0.04"', 'ctrlrange="0 0"'),
    ('range="0 0.04"', 'range="0 0"'), ('<equality><joint joint1="left" joint2="right"/></equality>', ""),
    ('<geom type="box" size="0.01 0.004 0.025"/>', ""), ('<geom type="box" size="0.01 0.004 0.025"/>',
                                                           '<geom type="box" size="0.01 0.004 0.025" contype="0" conaffinity="0"/>'),
    ('<geom type="box" size="0.02 0.05 0.01"/>', ""), ('axis="0 -1 0"', 'axis="0 1 0"'), ('axis="0 1 0"', 'axis="0 0 1"'),
    ('</actuator>', '<motor name="extra" joint="left"/></actuator>'), ('tendon="split"', 'joint="left"'),
    ('size="0.01 0.004 0.025"', 'size="0.01 0.004 1e9"'), ('coef="0.5"', 'coef="0"'),
]


@st.composite
def broken_mjcf(draw: st.DrawFn) -> str:
    text = HAND
    for old, new in draw(st.lists(st.sampled_from(EDITS), min_size=1, max_size=3)):
        text = text.replace(old, new, 1)
    if draw(st.integers(0, 2)):
        return text
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(text)))
        j = draw(st.integers(i, min(len(text), i + 40)))
        edit = draw(st.sampled_from(["delete", "insert", "replace"]))
        piece = draw(st.sampled_from(PIECES) | st.text(max_size=8))
        text = text[:i] + ("" if edit == "delete" else piece) + (text[j:] if edit != "insert" else text[i:])
    return text


def test_the_unbroken_hand_loads(folder: Path) -> None:
    p = folder / "hand.xml"
    p.write_text(HAND)
    assert load_gripper(str(p)).geometry.max_opening > 0.05  # so broken variants start from a valid model


@settings(SETTINGS, max_examples=50)
@given(broken_mjcf() | st.text(max_size=120))
def test_load_gripper_raises_only_pbss_errors(folder: Path, text: str) -> None:
    p = folder / "broken.xml"
    p.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        g = load_gripper(str(p))
    except PbssError as e:
        event(_kind(e))
        return
    event("loaded")
    assert isinstance(g, Gripper)
