"""Determinism: the same inputs and seed give the same bytes, across runs and across hst / hmt."""

from __future__ import annotations

import json
import time
import zipfile
from pathlib import Path

import pytest

from pbss_engine.cache import ZIP_DATE
from pbss_engine.config import load_config
from pbss_engine.mesh.demo import demo_object
from pbss_engine.orchestration import stages

pytestmark = pytest.mark.slow  # four demo-mug runs: ~9 s

# everything a run writes but run.json (timings, machine) and config.json (it names the mode)
COMPARED = ("grasps.xml", "grasps.npz", "trajectories.npz", "results.json", "candidates.json",
            "confirmations.json", "confirmations.npz",
            "scene/scene.xml", "scene/scene.json", "scene/object_visual.stl")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> dict[str, Path]:
    """The demo mug, heavy and slippery so that outcomes vary, run hst, hmt, then hst again."""
    base = tmp_path_factory.mktemp("determinism")
    obj = demo_object(base)
    out: dict[str, Path] = {}
    t_first = 0.0
    for name, mode in (("hst", "hst"), ("hmt", "hmt"), ("again", "hst")):
        if name == "again":  # zip dates have a 2 s resolution: a stamped time would differ now
            time.sleep(max(0.0, t_first + 2.1 - time.time()))
        cfg = load_config(None, {"object": str(obj), "max_candidates": 20, "mode": mode, "workers": 2,
                                 "trial.gravity": "five", "physics.friction": 0.05, "physics.density": 3000.0,
                                 "trial.batch_size": 16})
        out[name] = base / name
        stages.run_pipeline(cfg, out=out[name], cache_dir=cache_dir)
        t_first = t_first or time.time()
    return out


def test_outputs_are_byte_identical_across_modes_and_runs(runs: dict[str, Path]) -> None:
    counts = json.loads((runs["hst"] / "run.json").read_text())["counts"]
    assert sum(v > 0 for v in counts.values()) >= 2, counts  # more than one kind of outcome to agree on
    assert json.loads((runs["hmt"] / "run.json").read_text())["machine"]["workers"] == 2
    files = [f for f in COMPARED if (runs["hst"] / f).exists()]
    assert {"grasps.xml", "grasps.npz", "trajectories.npz"} <= set(files)
    if (runs["hst"] / "grasps.h5").exists():
        files.append("grasps.h5")
    for f in files:
        ref = (runs["hst"] / f).read_bytes()
        assert (runs["hmt"] / f).read_bytes() == ref, f"{f}: hmt differs from hst"
        assert (runs["again"] / f).read_bytes() == ref, f"{f}: a second run differs"


def test_npz_files_carry_no_timestamp(runs: dict[str, Path]) -> None:
    for name in ("grasps.npz", "trajectories.npz"):
        with zipfile.ZipFile(runs["hst"] / name) as zf:
            assert {i.date_time for i in zf.infolist()} == {ZIP_DATE}, name


def test_run_json_differs_only_where_it_should(runs: dict[str, Path]) -> None:
    a = json.loads((runs["hst"] / "run.json").read_text())
    b = json.loads((runs["again"] / "run.json").read_text())
    for d in (a, b):
        d.pop("timings_s")
        d.pop("config")  # it names --out
        for key in ("cached", "decomposition_cached"):  # the first run built the scene, the others reused it
            d["scene"].pop(key, None)
    assert a == b
