from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import data_path
from pbss_engine.errors import ConfigError, MeshError
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.decompose import (
    DecompositionConfig,
    convexity,
    decompose,
    decomposition_key,
    effective_decomposition,
)
from pbss_engine.mesh.load import load_mesh, object_from_trimesh
from pbss_engine.mesh.mass import mass_properties


def _pbss(*args: str, env_cache: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "pbss_engine.cli", *args],
        capture_output=True, text=True, env={**__import__("os").environ, "PBSS_CACHE": str(env_cache)},
        check=False,
    )


def test_units_inferred_and_overridden(tmp_path: Path) -> None:
    box = trimesh.creation.box((40.0, 30.0, 20.0))  # a file in millimetres
    p = tmp_path / "box_mm.stl"
    box.export(p)
    obj = load_mesh(p)
    assert obj.scale == 0.001 and "millimetres" in obj.scale_reason
    np.testing.assert_allclose(sorted(obj.extents), [0.02, 0.03, 0.04], atol=1e-9)
    obj2 = load_mesh(p, scale=0.0005)
    np.testing.assert_allclose(obj2.extents.max(), 0.02, atol=1e-9)
    small = trimesh.creation.box((0.04, 0.03, 0.02))
    q = tmp_path / "box_m.obj"
    small.export(q)
    assert load_mesh(q).scale == 1.0


def test_egad_style_fit(tmp_path: Path) -> None:
    p = tmp_path / "cube.stl"
    trimesh.creation.box((70.0, 70.0, 70.0)).export(p)
    obj = load_mesh(p, fit_opening=0.08)
    # largest to the opening, then shrunk so the smallest is <= 0.8 x opening
    assert obj.extents.min() == pytest.approx(0.064, abs=1e-6)


def test_bad_inputs(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="does not exist"):
        load_mesh(tmp_path / "nope.obj")
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(MeshError, match="not a mesh"):
        load_mesh(txt)
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00\x01 this is not an stl")
    with pytest.raises(MeshError):
        load_mesh(garbage)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(MeshError, match="no triangles"):
        load_mesh(empty)
    with pytest.raises(ConfigError, match="scale"):
        trimesh.creation.box((1, 1, 1)).export(tmp_path / "b.obj")
        load_mesh(tmp_path / "b.obj", scale=-1.0)


def test_non_watertight_uses_hull_volume(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    box = trimesh.creation.box((0.04, 0.04, 0.04))
    box.update_faces(np.arange(len(box.faces)) != 0)  # punch a hole
    p = tmp_path / "open_box.obj"
    box.export(p)
    obj = load_mesh(p)
    props = mass_properties(obj, 1000.0)
    assert props.mass == pytest.approx(0.064, rel=0.02)


def test_decomposition_is_cached(tmp_path: Path) -> None:
    p = tmp_path / "l.obj"
    a = trimesh.creation.box((0.06, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.02, 0.06))
    b.apply_translation([0.02, 0, 0.02])
    trimesh.boolean.union([a, b], engine="manifold").export(p)
    obj = load_mesh(p)
    cfg = DecompositionConfig()
    d1 = decompose(obj, cfg, cache_dir=tmp_path / "cache")
    d2 = decompose(obj, cfg, cache_dir=tmp_path / "cache")
    assert not d1.cached and d2.cached
    assert len(d1.hulls) == len(d2.hulls) >= 2
    d3 = decompose(obj, DecompositionConfig(threshold=0.2), cache_dir=tmp_path / "cache")
    assert not d3.cached  # other parameters, other cache entry


def test_decomposition_config_validated() -> None:
    with pytest.raises(ConfigError, match="max_convex_hull"):
        DecompositionConfig(max_convex_hull=0)
    with pytest.raises(ConfigError, match="convex_ratio"):
        DecompositionConfig(convex_ratio=1.5)
    with pytest.raises(ConfigError, match="simplify_faces"):
        DecompositionConfig(simplify_faces=10)
    with pytest.raises(ConfigError, match="preprocess_resolution"):
        DecompositionConfig(preprocess_resolution=0)


def test_nearly_convex_object_skips_coacd(tmp_path: Path) -> None:
    """An object at least ``convex_ratio`` convex is its own hull, decimated to max_ch_vertex
    vertices (inside the true hull, within a few per cent of its volume); a concave one is not."""
    sphere = object_from_trimesh(trimesh.creation.icosphere(subdivisions=4, radius=0.03), name="sphere")
    assert convexity(sphere.mesh) > 0.999
    cfg = DecompositionConfig(convex_ratio=0.98, max_ch_vertex=64)
    dec = decompose(sphere, cfg, cache_dir=tmp_path)
    assert len(dec.hulls) == 1 and len(dec.hulls[0][0]) <= 64
    assert 0.9 * sphere.mesh.volume < dec.volume <= sphere.mesh.volume * (1 + 1e-9)
    # which options key the entry: the hull depends only on max_ch_vertex and decimate
    other = effective_decomposition(sphere, DecompositionConfig(convex_ratio=0.95, threshold=0.2))
    assert decomposition_key(sphere, other) == decomposition_key(sphere, effective_decomposition(sphere, cfg))
    assert decompose(sphere, DecompositionConfig(convex_ratio=0.9, threshold=0.3), cache_dir=tmp_path).cached
    a = trimesh.creation.box((0.06, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.02, 0.06))
    b.apply_translation([0.02, 0, 0.02])
    ell = object_from_trimesh(trimesh.boolean.union([a, b], engine="manifold"), name="ell")
    assert convexity(ell.mesh) < 0.98
    assert effective_decomposition(ell, cfg) == DecompositionConfig(max_ch_vertex=64, convex_ratio=0.0)  # no skip
    assert len(decompose(ell, cfg, cache_dir=tmp_path).hulls) >= 2


def test_simplified_input_decomposes_fewer_faces(tmp_path: Path) -> None:
    """simplify_faces decimates a finer mesh before CoACD; a coarser one keys like the option off."""
    pytest.importorskip("fast_simplification")  # the optional extra '.[simplify]'
    ring = object_from_trimesh(trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.02, sections=64),
                               name="ring")
    faces = len(ring.mesh.faces)
    coarse = DecompositionConfig(simplify_faces=faces, mcts_iterations=20, mcts_nodes=5)
    assert effective_decomposition(ring, coarse) == DecompositionConfig(mcts_iterations=20, mcts_nodes=5, convex_ratio=0.0)
    from pbss_engine.mesh.decompose import _coacd_input

    fine = DecompositionConfig(simplify_faces=faces // 2, mcts_iterations=20, mcts_nodes=5)
    simple = _coacd_input(ring, fine)
    assert len(simple.faces) <= faces // 2 + 2 and simple.is_watertight
    dec = decompose(ring, fine, cache_dir=tmp_path)
    assert len(dec.hulls) >= 3  # still a ring, not one hull
    assert abs(dec.volume - ring.mesh.volume) / ring.mesh.volume < 0.25


def test_vhacd_decomposes_a_ring_into_hulls_covering_it(tmp_path: Path) -> None:
    """method "vhacd": a ring comes out as several closed convex parts whose volume is the ring's
    within 25 %, cached under its own key; CoACD's keys do not name the V-HACD fields."""
    pytest.importorskip("vhacdx")  # the optional extra '.[vhacd]'
    from pbss_engine.mesh.decompose import decomposition_fields

    ring = object_from_trimesh(trimesh.creation.annulus(r_min=0.02, r_max=0.03, height=0.02, sections=64),
                               name="ring")
    cfg = DecompositionConfig(method="vhacd", max_convex_hull=16, vhacd_resolution=20_000)
    dec = decompose(ring, cfg, cache_dir=tmp_path)
    assert 3 <= len(dec.hulls) <= 16 and not dec.cached
    for v, f in dec.hulls:
        hull = trimesh.Trimesh(v, f)
        assert hull.is_watertight and hull.volume > 0 and len(v) <= cfg.max_ch_vertex
    assert abs(dec.volume - ring.mesh.volume) / ring.mesh.volume < 0.25
    again = decompose(ring, cfg, cache_dir=tmp_path)
    assert again.cached and [v.tolist() for v, _ in again.hulls] == [v.tolist() for v, _ in dec.hulls]
    assert decomposition_key(ring, cfg) != decomposition_key(ring, DecompositionConfig())
    assert not {"method", "vhacd_resolution", "vhacd_error"} & set(decomposition_fields(DecompositionConfig()))
    assert "threshold" not in decomposition_fields(cfg)  # CoACD's options do not key a V-HACD entry
    with pytest.raises(ConfigError, match="method"):
        DecompositionConfig(method="vhacd4")
    with pytest.raises(ConfigError, match="vhacd_resolution"):
        DecompositionConfig(method="vhacd", vhacd_resolution=10)


@pytest.mark.slow
def test_prepare_egad_mesh(tmp_path: Path) -> None:
    """CoACD on a real EGAD mesh: <= 150 hulls, volume within 10 %, second call from the cache."""
    mesh = data_path("egad_eval", "G2.obj")
    r1 = _pbss("prepare", str(mesh), "--gripper", "franka_hand", "--fit", "--json", env_cache=tmp_path)
    assert r1.returncode == 0, r1.stderr
    info = json.loads(r1.stdout)
    assert 1 <= info["hulls"] <= 150
    assert info["mass_kg"] > 0 and Path(info["scene_xml"]).is_file() and not info["cached"]
    obj = load_mesh(mesh, fit_opening=load_gripper("franka_hand").geometry.max_opening)
    dec = decompose(obj, DecompositionConfig(), cache_dir=tmp_path)
    assert dec.cached
    assert abs(dec.volume - obj.mesh.volume) / obj.mesh.volume < 0.10
    r2 = _pbss("prepare", str(mesh), "--gripper", "franka_hand", "--fit", "--json", env_cache=tmp_path)
    info2 = json.loads(r2.stdout)
    # served from the cache: no CoACD (which takes 10-25 s here), well under a second
    assert info2["cached"] and info2["seconds"] < 1.0
