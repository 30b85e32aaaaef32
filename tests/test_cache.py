"""Cache integrity: corrupt entries are detected and rebuilt, concurrent runs build an entry once."""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pbss_engine.cache import key_lock, manifest_bytes, npz_bytes, verify
from pbss_engine.errors import CacheError
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.mesh.decompose import DecompositionConfig, decompose, decomposition_key
from pbss_engine.mesh.load import object_from_trimesh
from pbss_engine.trials.scene import load_scene, prepare_scene

BOX = object_from_trimesh(trimesh.creation.box((0.04, 0.03, 0.05)), name="box")
DEC = DecompositionConfig(resolution=20, mcts_iterations=20, mcts_nodes=5, max_convex_hull=8)
GRIPPER = load_gripper("franka_hand")


def damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif how == "flip":
        i = len(data) // 2
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :])
    elif how == "edit":  # still well-formed, only the checksum can tell
        if path.suffix == ".npz":
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
            arrays["v0"] = arrays["v0"] + 1e-3
            path.write_bytes(npz_bytes(arrays))
        else:
            m = re.search(rb'(mass="|"mass_kg": )\d', data)  # a number, so the file still loads
            assert m is not None
            i = m.end() - 1
            path.write_bytes(data[:i] + (b"7" if data[i : i + 1] != b"7" else b"3") + data[i + 1 :])
    elif how == "delete":
        path.unlink()
    else:
        raise AssertionError(how)
    assert not path.exists() or path.read_bytes() != data


def scene_files(folder: Path) -> dict[str, bytes]:
    """What a scene entry holds, minus scene.json's timing."""
    out = {p.name: p.read_bytes() for p in folder.iterdir() if p.name not in ("scene.json", "manifest.json")}
    meta = json.loads((folder / "scene.json").read_text())
    meta.pop("decomposition_seconds")
    out["scene.json"] = json.dumps(meta, sort_keys=True).encode()
    return out


def no_leftovers(cache: Path) -> None:
    """No temporary files or folders beside the entries (a build always finishes or cleans up)."""
    left = [p.name for sub in ("hulls", "scenes") if (cache / sub).exists() for p in (cache / sub).iterdir()
            if p.name.startswith(".")]
    assert left == []


@pytest.fixture
def built(tmp_path: Path) -> tuple[Path, Path, dict[str, bytes]]:
    """A fresh cache with one scene: (cache, scene folder, its files)."""
    cache = tmp_path / "cache"
    s = prepare_scene(BOX, GRIPPER, decomposition=DEC, cache_dir=cache)
    assert not s.cached
    folder = Path(s.xml_path).parent
    assert verify(folder / "manifest.json") == ""
    return cache, folder, scene_files(folder)


@pytest.mark.parametrize(("name", "how"), [
    ("scene.xml", "truncate"), ("scene.xml", "flip"), ("scene.xml", "edit"), ("scene.json", "flip"),
    ("scene.json", "truncate"), ("scene.json", "edit"),
    ("object_visual.stl", "flip"), ("scene.xml", "delete"), ("scene.json", "delete"),
    ("object_visual.stl", "delete"), ("manifest.json", "delete"), ("manifest.json", "flip"),
])
def test_corrupt_scene_entry_is_rebuilt(built: tuple[Path, Path, dict[str, bytes]], name: str, how: str,
                                        caplog: pytest.LogCaptureFixture) -> None:
    cache, folder, before = built
    damage(folder / name, how)
    with caplog.at_level(logging.WARNING, logger="pbss_engine.trials.scene"):
        s = prepare_scene(BOX, GRIPPER, decomposition=DEC, cache_dir=cache)
    assert not s.cached and s.decomposition_cached  # rebuilt from the (intact) cached hulls
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and folder.name in warned[0] and "rebuilding" in warned[0], warned
    assert scene_files(folder) == before
    assert prepare_scene(BOX, GRIPPER, decomposition=DEC, cache_dir=cache).cached
    no_leftovers(cache)


def test_intact_entry_is_reused_without_warning(built: tuple[Path, Path, dict[str, bytes]],
                                                caplog: pytest.LogCaptureFixture) -> None:
    cache, folder, before = built
    with caplog.at_level(logging.WARNING):
        s = prepare_scene(BOX, GRIPPER, decomposition=DEC, cache_dir=cache)
    assert s.cached and not caplog.records
    assert scene_files(folder) == before


def test_load_scene_refuses_a_corrupt_folder(built: tuple[Path, Path, dict[str, bytes]]) -> None:
    _, folder, _ = built
    load_scene(folder / "scene.xml")  # intact: loads
    damage(folder / "scene.xml", "flip")
    with pytest.raises(CacheError, match=r"scene\.xml does not match its checksum"):
        load_scene(folder / "scene.xml")


def test_load_scene_reads_folders_without_a_manifest(built: tuple[Path, Path, dict[str, bytes]]) -> None:
    _, folder, _ = built
    (folder / "manifest.json").unlink()
    assert load_scene(folder / "scene.xml").hulls >= 1


def hull_files(cache: Path) -> tuple[Path, Path]:
    key = decomposition_key(BOX, DEC)
    return cache / "hulls" / f"{key}.npz", cache / "hulls" / f"{key}.manifest.json"


@pytest.mark.parametrize("how", ["truncate", "flip", "edit", "delete"])
def test_corrupt_hull_entry_is_rebuilt(tmp_path: Path, how: str, caplog: pytest.LogCaptureFixture) -> None:
    first = decompose(BOX, DEC, cache_dir=tmp_path)
    assert not first.cached
    npz, manifest = hull_files(tmp_path)
    assert verify(manifest) == ""
    damage(npz, how)
    with caplog.at_level(logging.WARNING, logger="pbss_engine.mesh"):
        again = decompose(BOX, DEC, cache_dir=tmp_path)
    assert not again.cached  # CoACD ran again
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and npz.name in warned[0], warned
    assert len(again.hulls) == len(first.hulls)
    for (v0, f0), (v1, f1) in zip(first.hulls, again.hulls, strict=True):
        np.testing.assert_array_equal(v0, v1)
        np.testing.assert_array_equal(f0, f1)
    assert verify(manifest) == ""
    assert decompose(BOX, DEC, cache_dir=tmp_path).cached
    no_leftovers(tmp_path)


def test_hull_entry_without_manifest(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Entries from before manifests: adopted when every array reads back, rebuilt when not."""
    first = decompose(BOX, DEC, cache_dir=tmp_path)
    npz, manifest = hull_files(tmp_path)
    manifest.unlink()
    with caplog.at_level(logging.WARNING):
        adopted = decompose(BOX, DEC, cache_dir=tmp_path)
    assert adopted.cached and not caplog.records and verify(manifest) == ""
    np.testing.assert_array_equal(adopted.hulls[0][0], first.hulls[0][0])
    manifest.unlink()
    damage(npz, "flip")  # the zip's CRC-32 catches it
    with caplog.at_level(logging.WARNING):
        rebuilt = decompose(BOX, DEC, cache_dir=tmp_path)
    assert not rebuilt.cached and any("no manifest" in r.getMessage() for r in caplog.records)
    assert verify(manifest) == ""


def test_npz_bytes_are_stable_and_loadable(tmp_path: Path) -> None:
    arrays = {"a": np.arange(5.0), "s": np.array(["x", "yz"]), "n": np.array(3)}
    data = npz_bytes(arrays)
    time.sleep(2.1)  # zip dates have a 2 s resolution: np.savez would now stamp another time
    assert npz_bytes(arrays) == data
    (tmp_path / "a.npz").write_bytes(data)
    with np.load(tmp_path / "a.npz") as z:
        assert list(z.files) == ["a", "s", "n"]
        np.testing.assert_array_equal(z["s"], arrays["s"])
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_manifest_detects_a_same_size_change(tmp_path: Path) -> None:
    (tmp_path / "f").write_bytes(b"abcd")
    (tmp_path / "manifest.json").write_bytes(manifest_bytes({"f": b"abcd"}))
    assert verify(tmp_path / "manifest.json") == ""
    (tmp_path / "f").write_bytes(b"abce")
    assert "checksum" in verify(tmp_path / "manifest.json")
    (tmp_path / "manifest.json").write_text("{")
    assert "unreadable" in verify(tmp_path / "manifest.json")


def test_key_lock_excludes_other_processes(tmp_path: Path) -> None:
    lock = tmp_path / "k.lock"
    probe = ("import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR)\n"
             "try:\n    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB); print('free')\n"
             "except BlockingIOError:\n    print('held')")
    with key_lock(lock):
        held = subprocess.run([sys.executable, "-c", probe, str(lock)], capture_output=True, text=True, check=True)
    free = subprocess.run([sys.executable, "-c", probe, str(lock)], capture_output=True, text=True, check=True)
    assert (held.stdout.strip(), free.stdout.strip()) == ("held", "free")


# Each process: CoACD made slow (1 s) and counted, then `pbss prepare --json`, started together.
CHILD = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import coacd
    real = coacd.run_coacd
    def slow(*a, **k):
        with open(sys.argv[3], "a") as f:
            f.write("coacd\\n")
        time.sleep(1.0)
        return real(*a, **k)
    coacd.run_coacd = slow
    from pbss_engine.cli import main
    Path(sys.argv[4] + ".ready").touch()
    while not Path(sys.argv[5]).exists():
        time.sleep(0.01)
    sys.exit(main(["prepare", sys.argv[1], "--gripper", "franka_hand", "--cache", sys.argv[2], "--json"]))
""")


@pytest.mark.slow
def test_two_processes_share_one_cache(tmp_path: Path) -> None:
    mesh = tmp_path / "ell.obj"  # not convex: CoACD runs (a convex object skips it)
    a = trimesh.creation.box((0.06, 0.02, 0.02))
    b = trimesh.creation.box((0.02, 0.02, 0.06))
    b.apply_translation([0.02, 0, 0.02])
    trimesh.boolean.union([a, b], engine="manifold").export(mesh)
    cache, calls, go = tmp_path / "cache", tmp_path / "coacd_calls", tmp_path / "go"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]), *sys.path])}
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, str(mesh), str(cache), str(calls), str(tmp_path / f"p{i}"),
                               str(go)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for i in range(2)]
    deadline = time.monotonic() + 120
    while not all((tmp_path / f"p{i}.ready").exists() for i in range(2)):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        time.sleep(0.02)
    go.touch()  # both have pbss imported: they ask for the same entry within milliseconds
    outs = [p.communicate(timeout=180) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    infos = [json.loads(o[0].strip().splitlines()[-1]) for o in outs]
    assert sorted(i["cached"] for i in infos) == [False, True]  # one built it, the other reused it
    assert infos[0]["scene_xml"] == infos[1]["scene_xml"]
    assert calls.read_text().count("coacd") == 1
    folder = Path(infos[0]["scene_xml"]).parent
    assert verify(folder / "manifest.json") == ""
    assert len([p for p in (cache / "scenes").iterdir() if p.is_dir()]) == 1
    no_leftovers(cache)
