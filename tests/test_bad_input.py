"""Bad input, met as users meet it: `pbss` on each kind of bad file, config, gripper and flag exits
2 with exactly one line on stderr (``pbss: error: …``) naming the problem and the fix, and never a
traceback.

Mesh cases go through `pbss sample` (cheap: no convex decomposition); tiny meshes are made here.
Each `pbss` process costs ~1.3 s of imports, so one case of each kind of failure (a mesh the parser
rejects, a bad config, a bad flag for argparse and for the engine, a broken gripper MJCF) runs as a
real subprocess, where a stray log line or traceback would show; every other case calls
``cli.main`` in-process, its stdout and stderr captured at the file descriptors (so output that
MuJoCo or another C library writes directly would still fail the one-line check).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import PARALLEL_JAW_MJCF
from pbss_engine.config import load_config
from pbss_engine.errors import ConfigError, GripperError, MeshError
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.load import check_fits_gripper, load_mesh

ROOT = Path(__file__).resolve().parents[1]


def pbss(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PBSS_CACHE": str(cwd / "cache"), "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pbss_engine.cli", *args], capture_output=True, text=True,
                          env=env, cwd=cwd, check=False, timeout=300)


def _is_progress(line: str) -> bool:
    return line.startswith("pbss: ") and not line.startswith(("pbss: error: ", "pbss: internal error"))


def assert_one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    # progress lines of stages that ran before the input was refused (sampling, for an object the
    # sampler finds nothing to grasp on) may come first; the error itself is one line
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not _is_progress(ln)]
    assert len(lines) == 1, r.stderr
    assert r.returncode == 2, (r.returncode, r.stderr)
    line = lines[0]
    assert line.startswith("pbss: error: "), line
    for n in needles:
        assert n in line, f"{n!r} not in {line!r}"
    return line


@pytest.fixture
def run_pbss(tmp_path: Path, capfd: pytest.CaptureFixture[str],
             monkeypatch: pytest.MonkeyPatch) -> Callable[..., subprocess.CompletedProcess[str]]:
    """`pbss ARGS` in tmp_path: a subprocess when ``real``, else ``cli.main`` in this process."""
    from pbss_engine import cli

    def run(*args: str, real: bool) -> subprocess.CompletedProcess[str]:
        if real:
            return pbss(*args, cwd=tmp_path)
        monkeypatch.chdir(tmp_path)
        monkeypatch.setenv("PBSS_CACHE", str(tmp_path / "cache"))
        capfd.readouterr()
        try:
            rc: object = cli.main(list(args))
        except SystemExit as e:  # argparse
            rc = e.code
        out = capfd.readouterr()
        return subprocess.CompletedProcess(args, rc, out.out, out.err)  # type: ignore[arg-type]

    return run


# -- tiny files -----------------------------------------------------------------------------------


def _box(tmp: Path, name: str, size: tuple[float, float, float]) -> Path:
    p = tmp / name
    trimesh.creation.box(size).export(p)
    return p


def _text(tmp: Path, name: str, text: str) -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _bytes(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


def _folder(tmp: Path, name: str) -> Path:
    p = tmp / name
    p.mkdir()
    return p


TETRA_OBJ = "v 0 0 0\nv 0.04 0 0\nv 0 {y} 0\nv 0 0 0.04\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def _two_boxes(tmp: Path) -> Path:
    a = trimesh.creation.box((0.03, 0.03, 0.03))
    b = a.copy()
    b.apply_translation([0.05, 0.0, 0.0])
    p = tmp / "two_bodies.obj"
    trimesh.util.concatenate([a, b]).export(p)
    return p


def _flat(tmp: Path) -> Path:
    p = tmp / "flat.obj"
    trimesh.Trimesh(np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], float),
                    np.array([[0, 1, 2], [1, 3, 2]])).export(p)
    return p


def _unreadable(tmp: Path) -> Path:
    """A mesh-named file whose read fails even for root: /proc/self/mem read at offset 0 is EIO."""
    if not Path("/proc/self/mem").exists():
        pytest.skip("needs Linux /proc")
    p = tmp / "unreadable.obj"
    p.symlink_to("/proc/self/mem")
    return p


MESH_CASES: dict[str, tuple[Callable[[Path], Path], tuple[str, ...], tuple[str, ...]]] = {
    # name: (make the file, extra flags, what the one line must say)
    "missing": (lambda t: t / "missing.obj", (), ("does not exist", "OBJ or STL")),
    "folder": (lambda t: _folder(t, "meshes.obj"), (), ("is a folder",)),
    "unreadable": (_unreadable, (), ("cannot read", "permissions")),
    "wrong suffix": (lambda t: _text(t, "notes.txt", "hello"), (), ("not a mesh file", ".obj")),
    "text as obj": (lambda t: _text(t, "words.obj", "this is not a mesh\n"), (), ("no triangles", "not a mesh")),
    "bytes as stl": (lambda t: _bytes(t, "noise.stl", bytes(range(256)) * 3), (), ("no triangles",)),
    "empty": (lambda t: _text(t, "empty.obj", ""), (), ("no triangles", "empty")),
    "face index out of range": (lambda t: _text(t, "bad_face.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"), (),
                                ("cannot read", "re-export")),
    "nan vertex": (lambda t: _text(t, "nan.obj", TETRA_OBJ.format(y="nan")), (), ("NaN or infinite", "vertex 3")),
    "inf vertex": (lambda t: _text(t, "inf.obj", TETRA_OBJ.format(y="inf")), (), ("NaN or infinite",)),
    "flat": (_flat, (), ("flat", "closed solid")),
    "collinear": (lambda t: _text(t, "line.obj", "v 0 0 0\nv 0.02 0 0\nv 0.04 0 0\nv 0.06 0 0\nf 1 2 3\nf 2 3 4\n"),
                  (), ("one line",)),
    "mm read as m": (lambda t: _box(t, "cube_mm.stl", (70.0, 70.0, 70.0)), ("--scale", "1"),
                     ("70 m", "--scale 0.001")),
    "m read as mm": (lambda t: _box(t, "cube_m.stl", (0.07, 0.05, 0.04)), ("--scale", "0.001"),
                     ("70 µm", "--scale 1")),
    "inferred size implausible": (lambda t: _box(t, "huge.stl", (5000.0, 3000.0, 20.0)), (),
                                  ("5 m", "--scale")),
    "too large for the gripper": (lambda t: _box(t, "big.obj", (0.12, 0.12, 0.12)), (),
                                  ("too large for franka_hand", "80.0 mm", "--fit")),
    "several bodies": (_two_boxes, (), ("2 disconnected bodies", "--bodies largest", "--bodies merge")),
}


# one case of each kind of failure runs `pbss` itself (see the module's docstring); the rest in-process
REAL = {
    "face index out of range",  # a mesh trimesh's parser rejects
    "not JSON",  # a config file
    "unknown run mode",  # a flag argparse refuses
    "unknown gripper",  # a flag the engine refuses
    "XML syntax error",  # a gripper MJCF MuJoCo's parser refuses
}


def _cases(table: dict[str, object]) -> list[object]:
    return [pytest.param(name, name in REAL, id=f"{name}-{'cli' if name in REAL else 'main'}") for name in table]


@pytest.mark.parametrize(("case", "real"), _cases(MESH_CASES))  # type: ignore[arg-type]
def test_bad_mesh_is_one_line(case: str, real: bool, tmp_path: Path, run_pbss: Callable[..., object]) -> None:
    make, flags, needles = MESH_CASES[case]
    path = make(tmp_path)
    r = run_pbss("sample", str(path), "--samples", "50", "--out", str(tmp_path / "c.json"), *flags, real=real)
    assert_one_line_error(r, *needles)  # type: ignore[arg-type]
    assert not (tmp_path / "c.json").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_permission_denied_mesh(tmp_path: Path) -> None:
    p = _box(tmp_path, "secret.obj", (0.04, 0.04, 0.04))
    p.chmod(0)
    with pytest.raises(MeshError, match="cannot read.*permissions"):
        load_mesh(p)


# -- config ---------------------------------------------------------------------------------------


CONFIG_CASES: dict[str, tuple[str, tuple[str, ...]]] = {
    # name: (the config file's text, what the one line must say)
    "unknown nested key": ('{"sampler": {"num_sample": 3}}', ("unknown config key 'sampler.num_sample'",
                                                               "did you mean 'num_samples'?")),
    "unknown top key": ('{"sed": 3}', ("unknown config key 'sed'", "did you mean 'seed'?")),
    "unknown key, nothing near": ('{"zzz": 3}', ("unknown config key 'zzz'", "valid keys here are")),
    "wrong type": ('{"trial": {"close_steps": "many"}}', ("trial.close_steps must be an integer",)),
    "section not an object": ('{"metric": 0.5}', ("metric must be an object",)),
    "negative threshold": ('{"metric": {"pos_th": -0.001}}', ("metric.pos_th must be positive",)),
    "weights not summing to 1": ('{"metric": {"w_t": 0.7, "w_r": 0.7}}', ("metric.w_t + metric.w_r must be 1",)),
    "NaN": ('{"metric": {"threshold": NaN}}', ("metric.threshold must be a finite number",)),
    "zero steps": ('{"trial": {"close_steps": 0}}', ("trial.close_steps must be a positive integer",)),
    "negative count": ('{"sampler": {"num_samples": -5}}', ("sampler.num_samples must be ≥ 1",)),
    "negative workers": ('{"workers": -1}', ("workers must be ≥ 0",)),
    "negative seed": ('{"seed": -1}', ("seed must be an integer in [0",)),
    "angle out of range": ('{"sampler": {"antipodal_deg": 120}}', ("sampler.antipodal_deg must lie in (0, 90]",)),
    "zero timestep": ('{"physics": {"timestep": 0}}', ("physics.timestep must lie in",)),
    "bad solimp": ('{"physics": {"solimp": [0.99, 1.5, 0.001]}}', ("physics.solimp",)),
    "unknown material": ('{"physics": {"material": "cheese"}}', ("unknown material 'cheese'", "pla_printed")),
    "bad decomposition": ('{"decomposition": {"resolution": 0}}', ("decomposition.resolution must be ≥ 1",)),
    "zero gravity": ('{"trial": {"gravity_magnitude": 0}}', ("trial.gravity_magnitude",)),
    "bad bodies policy": ('{"bodies": "all"}', ("bodies must be one of refuse, largest, merge",)),
    "bad mode": ('{"mode": "fast"}', ("mode must be one of hst, hmt, interactive",)),
    "not JSON": ('{"seed": 3,}', ("is not valid JSON", "line 1")),
    "not an object": ("[1, 2, 3]", ("must hold a JSON object",)),
}


@pytest.mark.parametrize(("case", "real"), _cases(CONFIG_CASES))  # type: ignore[arg-type]
def test_bad_config_is_one_line(case: str, real: bool, tmp_path: Path, run_pbss: Callable[..., object]) -> None:
    text, needles = CONFIG_CASES[case]
    cfg = _text(tmp_path, "cfg.json", text)
    box = _box(tmp_path, "box.obj", (0.04, 0.04, 0.04))
    r = run_pbss("sample", str(box), "--config", str(cfg), "--out", str(tmp_path / "c.json"), real=real)
    assert_one_line_error(r, *needles)  # type: ignore[arg-type]


FLAG_CASES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # name: (arguments after `pbss`, what the one line must say); {box} is a good mesh
    "missing config file": (("sample", "{box}", "--config", "nope.json"), ("config file", "does not exist")),
    "zero samples": (("sample", "{box}", "--samples", "0"), ("sampler.num_samples must be ≥ 1",)),
    "negative scale": (("sample", "{box}", "--scale", "-1"), ("scale must be a positive number",)),
    "not a number": (("sample", "{box}", "--samples", "many"), ("argument --samples", "invalid int value")),
    "unknown gripper": (("sample", "{box}", "--gripper", "franka_hnd"),
                        ("unknown gripper 'franka_hnd'", "did you mean 'franka_hand'?", "robotiq_2f85", "MJCF",
                         "menagerie")),
    "missing gripper MJCF": (("sample", "{box}", "--gripper", "hands/nope.xml"), ("gripper MJCF", "does not exist")),
    "unknown run mode": (("run", "{box}", "--mode", "fast"), ("--mode", "invalid choice: 'fast'", "hst")),
    "unknown bodies policy": (("sample", "{box}", "--bodies", "all"), ("--bodies", "invalid choice", "largest")),
    "unknown command": (("smaple",), ("invalid choice: 'smaple'", "sample")),
    "unknown flag": (("sample", "{box}", "--frobnicate"), ("unrecognized arguments: --frobnicate",)),
    "missing argument": (("sample",), ("the following arguments are required: object",)),
}


@pytest.mark.parametrize(("case", "real"), _cases(FLAG_CASES))  # type: ignore[arg-type]
def test_bad_flag_is_one_line(case: str, real: bool, tmp_path: Path, run_pbss: Callable[..., object]) -> None:
    args, needles = FLAG_CASES[case]
    box = _box(tmp_path, "box.obj", (0.04, 0.04, 0.04))
    r = run_pbss(*(a.format(box=box) for a in args), real=real)
    assert_one_line_error(r, *needles)  # type: ignore[arg-type]


def test_each_real_case_names_a_case() -> None:
    """A misspelt name in REAL would quietly leave its kind of failure without a real `pbss` run."""
    assert REAL <= set(MESH_CASES) | set(CONFIG_CASES) | set(FLAG_CASES) | set(GRIPPER_CASES)


def test_config_error_in_process_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"did you mean 'num_samples'\?"):
        load_config(None, {"sampler.num_sample": 3})
    with pytest.raises(ConfigError, match=r"^metric\.pos_th must be positive"):  # named once, not "metric: metric."
        load_config(None, {"metric.pos_th": -1.0})
    with pytest.raises(ConfigError, match="finite"):
        load_config(None, {"trial.lift_height": float("inf")})
    with pytest.raises(ConfigError, match="trial.gravity direction"):
        load_config(None, {"trial.gravity": [[0.0, 0.0, 0.0]]})


# -- grippers -------------------------------------------------------------------------------------

ONE_FINGER = """<mujoco>
  <worldbody>
    <body name="palm">
      <geom type="box" size="0.04 0.01 0.01"/>
      <body name="finger" pos="0.02 0 -0.03">
        <joint name="slide" type="slide" axis="1 0 0" range="0 0.03"/>
        <geom type="box" size="0.005 0.01 0.02"/>
      </body>
    </body>
  </worldbody>
  <actuator><position name="finger" joint="slide" ctrlrange="0 0.03" kp="100"/></actuator>
</mujoco>
"""

GRIPPER_CASES: dict[str, tuple[str, tuple[str, ...]]] = {
    "XML syntax error": ("<mujoco><worldbody><body></worldbody></mujoco>",
                         ("cannot load gripper MJCF", "XML", "fix the file")),
    "not MJCF": ("hello", ("cannot load gripper MJCF",)),
    "no actuator": ('<mujoco><worldbody><body name="b"><geom type="box" size=".01 .01 .01"/></body></worldbody>'
                    "</mujoco>", ("no actuator", "finger_actuator")),
    "one finger": (ONE_FINGER, ("finger actuator 'finger'", "not two fingers")),
}


@pytest.mark.parametrize(("case", "real"), _cases(GRIPPER_CASES))  # type: ignore[arg-type]
def test_broken_gripper_mjcf_is_one_line(case: str, real: bool, tmp_path: Path,
                                        run_pbss: Callable[..., object]) -> None:
    text, needles = GRIPPER_CASES[case]
    xml = _text(tmp_path, "hand.xml", text)
    box = _box(tmp_path, "box.obj", (0.04, 0.04, 0.04))
    r = run_pbss("sample", str(box), "--gripper", str(xml), "--samples", "50", real=real)
    line = assert_one_line_error(r, *needles)  # type: ignore[arg-type]
    assert "hand.xml" in line


def test_missing_standard_parts_are_named(tmp_path: Path) -> None:
    from pbss_engine.gripper.registry import _measured

    with pytest.raises(GripperError, match=r"missing body 'g_ref'.*lift_actuator.*franka_hand.xml"):
        _measured("x", "x", "x.xml", ONE_FINGER, 1.0)


# -- mesh policies and real meshes ----------------------------------------------------------------


def test_bodies_policy(tmp_path: Path) -> None:
    p = _two_boxes(tmp_path)
    with pytest.raises(MeshError, match="2 disconnected bodies"):
        load_mesh(p)
    whole = load_mesh(p, bodies="merge")
    largest = load_mesh(p, bodies="largest")
    assert whole.extents[0] == pytest.approx(0.08) and largest.extents[0] == pytest.approx(0.03)
    assert len(largest.mesh.faces) == 12 and len(whole.mesh.faces) == 24
    # a mesh reduced to one body is not the file: caches keyed by the digest must tell them apart
    assert largest.digest != whole.digest
    with pytest.raises(ConfigError, match="bodies must be one of"):
        load_mesh(p, bodies="some")  # type: ignore[arg-type]


def test_debris_is_ignored_with_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    body = trimesh.creation.box((0.04, 0.04, 0.04))
    speck = trimesh.creation.box((0.001, 0.001, 0.001))  # 1/1600 of the body's surface
    speck.apply_translation([0.05, 0.0, 0.0])
    p = tmp_path / "speck.obj"
    trimesh.util.concatenate([body, speck]).export(p)
    with caplog.at_level("WARNING"):
        obj = load_mesh(p)
    assert "1 tiny disconnected piece" in caplog.text
    assert len(obj.mesh.faces) == 24  # kept: the file is used as it is


def test_texture_seams_are_not_bodies(tmp_path: Path) -> None:
    """Vertices split only by their texture coordinates belong to one body."""
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    faces = np.asarray(box.faces)
    verts = np.asarray(box.vertices)[faces.ravel()]  # every face its own three vertices
    lines = [f"v {x} {y} {z}" for x, y, z in verts] + [f"vt {i % 2} {i // 2 % 2}" for i in range(len(verts))]
    lines += [f"f {3 * i + 1}/{3 * i + 1} {3 * i + 2}/{3 * i + 2} {3 * i + 3}/{3 * i + 3}" for i in range(len(faces))]
    p = _text(tmp_path, "seams.obj", "\n".join(lines) + "\n")
    assert len(trimesh.load_mesh(p, process=True).split(only_watertight=False)) > 1  # as trimesh sees it
    obj = load_mesh(p)
    assert obj.extents.max() == pytest.approx(0.04)
    # welded by position: a closed box (its own volume, not its hull's) of 8 corners, as CoACD needs it
    assert obj.watertight and len(obj.mesh.vertices) == 8


def _textured_ply(tmp: Path) -> Path:
    from PIL import Image

    box = trimesh.creation.box((0.04, 0.03, 0.05))
    uv = np.random.default_rng(0).random((len(box.vertices), 2))
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.new("RGB", (4, 4), (200, 120, 40)))
    p = tmp / "textured.ply"
    box.export(p)
    return p


def test_every_accepted_format_loads(tmp_path: Path) -> None:
    """OBJ (with a material and texture), STL, PLY (with a texture), OFF and GLB; and an OBJ whose
    text is not UTF-8."""
    from pbss_engine.mesh.load import MESH_SUFFIXES

    box = trimesh.creation.box((0.04, 0.03, 0.05))
    files = [_save(box, tmp_path / f"box{suffix}") for suffix in MESH_SUFFIXES]
    files.append(_textured_ply(tmp_path))
    latin1 = tmp_path / "latin1.obj"
    latin1.write_bytes("# pièce exportée, © atelier\n".encode("latin-1") + (tmp_path / "box.obj").read_bytes())
    files.append(latin1)
    for f in files:
        obj = load_mesh(f)
        assert obj.watertight and obj.extents == pytest.approx([0.04, 0.03, 0.05]), f


MISSING_LIBRARY_CASES: dict[str, tuple[str, Callable[[Path], Path]]] = {
    # package: (the module trimesh imports, a file that needs it)
    "pillow": ("PIL", _textured_ply),
    "charset-normalizer": ("charset_normalizer",
                           lambda t: _bytes(t, "latin1.obj", b"# caf\xe9\n" + TETRA_OBJ.format(y="0.04").encode())),
}


@pytest.mark.parametrize("package", list(MISSING_LIBRARY_CASES))
def test_missing_library_is_named_not_blamed_on_the_file(package: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        run_pbss: Callable[..., object]) -> None:
    """trimesh imports Pillow and charset-normalizer only for some files: without them the file is
    fine and the one line names the package to install."""
    from pbss_engine.errors import MissingDependencyError

    module, make = MISSING_LIBRARY_CASES[package]
    p = make(tmp_path)
    for name in [m for m in sys.modules if m == module or m.startswith(module + ".")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, module, None)  # `import module` now raises ImportError
    with pytest.raises(MissingDependencyError, match=f"needs the Python package '{package}'.*pip install '{package}'"):
        load_mesh(p)
    r = run_pbss("sample", str(p), "--out", str(tmp_path / "c.json"), real=False)
    line = assert_one_line_error(r, p.name, package, "pip install")  # type: ignore[arg-type]
    assert "valid" not in line and "re-export" not in line, line


def test_too_large_allows_a_thin_direction(tmp_path: Path) -> None:
    """A 120 mm cube turned 45° about Z and X is wider than 80 mm along every axis but still
    120 mm across its faces; a 120 × 120 × 60 slab turned the same way fits across its thin side."""
    rot = trimesh.transformations.euler_matrix(np.pi / 4, 0.0, np.pi / 4)
    cube = trimesh.creation.box((0.12, 0.12, 0.12))
    cube.apply_transform(rot)
    slab = trimesh.creation.box((0.12, 0.12, 0.06))
    slab.apply_transform(rot)
    assert min(slab.extents) > 0.08  # every axis-aligned extent exceeds the opening
    with pytest.raises(MeshError, match="at least 120.0 mm wide"):
        check_fits_gripper(load_mesh(_save(cube, tmp_path / "cube.obj")), 0.08)
    obj = load_mesh(_save(slab, tmp_path / "slab.obj"))
    assert check_fits_gripper(obj, 0.08) is obj


def _save(mesh: trimesh.Trimesh, p: Path) -> Path:
    mesh.export(p)
    return p


@pytest.mark.slow
def test_shared_meshes_load_with_the_default_policy() -> None:
    from conftest import data_path
    from pbss_engine.mesh.demo import demo_mesh

    files = sorted(data_path("egad_eval").glob("*.obj")) + sorted(data_path("ycb").glob("*.obj"))
    assert len(files) >= 40
    franka = 0.0801
    for f in files:
        check_fits_gripper(load_mesh(f), franka)  # raises for any refused mesh
    assert len(demo_mesh().split(only_watertight=False)) == 1


# -- paths resolve relative to their own file -----------------------------------------------------


def test_config_paths_are_relative_to_the_config_file(tmp_path: Path) -> None:
    sub = tmp_path / "project"
    sub.mkdir()
    cfg = _text(sub, "cfg.json", json.dumps({"object": "meshes/big.obj", "gripper": "hands/hand.xml"}))
    loaded = load_config(cfg)
    assert loaded.object == str(sub / "meshes" / "big.obj")
    assert loaded.gripper == str(sub / "hands" / "hand.xml")
    assert load_config(cfg, {"object": "other.obj"}).object == "other.obj"  # overrides are taken as given
    named = _text(sub, "named.json", json.dumps({"gripper": "robotiq_2f85"}))
    assert load_config(named).gripper == "robotiq_2f85"


def test_cli_resolves_config_paths_from_the_config_folder(tmp_path: Path, run_pbss: Callable[..., object]) -> None:
    sub = tmp_path / "project"
    (sub / "meshes").mkdir(parents=True)
    _box(sub / "meshes", "big.obj", (0.12, 0.12, 0.12))
    cfg = _text(sub, "cfg.json", json.dumps({"object": "meshes/big.obj"}))
    # run from tmp_path: the object is found next to the config (and then refused as too large,
    # before any simulation)
    r = run_pbss("run", "--config", "project/cfg.json", "--out", str(tmp_path / "run"), real=False)
    assert_one_line_error(r, "big.obj", "too large")  # type: ignore[arg-type]
    # a flag is relative to the working folder: project/cfg.json's folder holds no meshes/big.obj
    r = run_pbss("run", "meshes/big.obj", "--config", str(cfg), real=False)
    assert_one_line_error(r, str(tmp_path / "meshes" / "big.obj"), "does not exist")  # type: ignore[arg-type]


def test_gripper_mjcf_includes_resolve_from_the_mjcf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    hands = tmp_path / "hands"
    (hands / "parts").mkdir(parents=True)
    (hands / "parts" / "actuators.xml").write_text(
        '<mujoco><actuator><position name="fingers" tendon="split" ctrlrange="0 0.04" kp="200"/>'
        "</actuator></mujoco>"
    )
    (hands / "hand.xml").write_text(PARALLEL_JAW_MJCF.replace("<!--actuators-->", '<include file="parts/actuators.xml"/>'))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    g = load_gripper(str(hands / "hand.xml"))
    assert g.geometry.max_opening > 0.05
    (hands / "parts" / "actuators.xml").unlink()
    with pytest.raises(GripperError, match="actuators.xml"):
        load_gripper(str(hands / "hand.xml"))


