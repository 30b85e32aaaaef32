"""Extra per-trial metrics: the protocol and registry, the built-in ``hold_slip`` against analytic
motions, and a metric written in this file flowing into results.json, the app's API and the
exports with no edit anywhere else; a run without extra metrics writes what it always wrote."""

from __future__ import annotations

import http.client
import json
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

import h5py
import numpy as np
import pytest
import trimesh

from pbss_engine.config import load_config
from pbss_engine.errors import ConfigError
from pbss_engine.metric import (
    MetricConfig,
    MetricContext,
    MetricField,
    get_metric,
    metric_names,
    register_metric,
    registered_metrics,
    unregister_metric,
)
from pbss_engine.metric.hold import HoldSlip, hold_records
from pbss_engine.orchestration import run_folder as pipeline
from pbss_engine.orchestration import stages
from pbss_engine.trials.runner import Trajectory, TrialConfig
from pbss_engine.trials.scene import PhysicsConfig

# -- hold_slip against analytic motions ---------------------------------------------------------------


def quat_z(deg: float) -> np.ndarray:
    h = np.deg2rad(deg) / 2.0
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def trajectory(trial: TrialConfig, *, n: int | None = None, v: float = 0.0, w_deg: float = 0.0,
               forces: np.ndarray | None = None, contacts: np.ndarray | None = None, dt: float = 0.002) -> Trajectory:
    """Records from the release: still during the lift, then ``v`` m and ``w_deg`` degrees about z
    per record during the hold (and on, through any later records)."""
    n = trial.nrecord if n is None else n
    first, _ = hold_records(trial)
    k = np.maximum(0, np.arange(n) - first)
    poses = np.zeros((n, 7))
    poses[:, 0] = 0.01 + v * k  # an offset, so the slip is a difference and not a position
    poses[:, 3:7] = np.array([quat_z(w_deg * x) for x in k]).reshape(n, 4)
    times = (trial.close_steps + np.arange(n) * trial.record_every) * dt
    return Trajectory("c", 0, "outer", times, poses,
                      np.ones((n, 3), np.int16) if contacts is None else contacts,
                      np.full((n, 3), 10.0) if forces is None else forces,
                      np.zeros((0, 1), np.float32), np.zeros(0), fell=n < trial.nrecord, steps=0)


def context(trial: TrialConfig) -> MetricContext:
    return MetricContext(trial=trial, physics=PhysicsConfig())


def test_hold_records_are_the_records_after_the_lift() -> None:
    assert hold_records(TrialConfig()) == (4, 8)  # lift 200, hold 200 steps, a record every 50
    # a lift that ends between two records: the hold starts at the first record after it
    assert hold_records(TrialConfig(lift_steps=190, hold_steps=210)) == (4, 8)
    assert hold_records(TrialConfig(lift_steps=200, hold_steps=200, shake_steps=100)) == (4, 8)


def test_hold_slip_of_a_steady_slide_and_turn() -> None:
    """0.5 mm and 1° per record over the 4 intervals of the hold: 2 mm, 4°, 2 mm in 0.4 s = 5 mm/s."""
    trial = TrialConfig()
    forces = np.full((trial.nrecord, 3), 10.0)
    forces[:, 1] = np.arange(trial.nrecord, dtype=float)  # the right finger is the weaker from record 0 to 9
    contacts = np.ones((trial.nrecord, 3), np.int16)
    contacts[6, 1] = 0  # one hold record of five without the right finger
    v = HoldSlip().compute(trajectory(trial, v=0.0005, w_deg=1.0, forces=forces, contacts=contacts), context(trial))
    assert v["slip_mm"] == pytest.approx(2.0, rel=1e-12)
    assert v["slip_deg"] == pytest.approx(4.0, rel=1e-9)
    assert v["slip_rate_mm_s"] == pytest.approx(2.0 / (4 * 50 * 0.002), rel=1e-12)
    assert v["grip_force_n"] == pytest.approx(np.mean([4.0, 5.0, 6.0, 7.0, 8.0]), rel=1e-12)
    assert v["held_fraction"] == pytest.approx(4 / 5)


def test_hold_slip_ignores_the_lift_and_the_shake() -> None:
    """Movement before the hold (the lift) and after it (the shake) is not slip during the hold."""
    trial = TrialConfig(shake_steps=100)
    t = trajectory(trial)
    p = t.poses.copy()
    p[:4, 0] -= 0.003 * np.arange(4)[::-1]  # it moved during the lift ...
    p[9:, 0] += 0.01  # ... and during the shake, but not in the hold
    v = HoldSlip().compute(Trajectory(t.candidate_id, 0, "outer", t.times, p, t.contacts, t.forces, t.qpos,
                                      t.qpos_times, fell=False, steps=0), context(trial))
    assert v["slip_mm"] == 0.0 and v["slip_deg"] == 0.0 and v["slip_rate_mm_s"] == 0.0


def test_hold_slip_is_undefined_without_a_hold() -> None:
    trial = TrialConfig()
    fell_in_lift = HoldSlip().compute(trajectory(trial, n=4, v=0.001), context(trial))
    assert set(fell_in_lift.values()) == {None}
    # a fall one record into the hold still measures the hold's first interval
    part = HoldSlip().compute(trajectory(trial, n=6, v=0.001), context(trial))
    assert part["slip_mm"] == pytest.approx(1.0) and part["slip_rate_mm_s"] == pytest.approx(1.0 / 0.1)


# -- the registry ---------------------------------------------------------------------------------


def test_the_registry_has_the_built_in_and_names_the_valid_ones() -> None:
    assert "hold_slip" in metric_names()
    assert isinstance(get_metric("hold_slip"), HoldSlip)
    with pytest.raises(ConfigError, match=r"unknown metric 'hold_slp'.*did you mean 'hold_slip'\?.*hold_slip"):
        get_metric("hold_slp")
    with pytest.raises(ConfigError, match="did you mean 'hold_slip'"):  # the config loader checks, before a run
        load_config(None, {"object": "x.obj", "metric.extra": ["hold_slp"]})
    with pytest.raises(ConfigError, match="twice"):
        MetricConfig(extra=("hold_slip", "hold_slip"))


def test_an_unknown_metric_on_the_command_line_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from pbss_engine.cli import main

    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    assert main(["run", str(mesh), "--extra-metric", "hold_slp", "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "did you mean 'hold_slip'" in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # refused before anything was written


class Bare:
    name = "bare"
    description = "no fields"
    fields: tuple[MetricField, ...] = ()

    def compute(self, trajectory: Trajectory, context: MetricContext) -> Mapping[str, float | None]:
        return {}


def test_register_refuses_what_is_not_a_metric() -> None:
    with pytest.raises(ConfigError, match="not a PBSS metric"):
        register_metric(object())  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="at least one MetricField"):
        register_metric(Bare)
    reserved = type("Pbss", (Bare,), {"name": "pbss", "fields": (MetricField("x", "", "x"),)})
    with pytest.raises(ConfigError, match="not flex or pbss"):
        register_metric(reserved)
    assert "bare" not in metric_names() and "pbss" not in metric_names()


def test_an_installed_package_adds_a_metric_by_entry_point(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A real distribution on sys.path with a ``pbss.metrics`` entry point, found as pbss finds it."""
    (tmp_path / "pbss_tilt_metric.py").write_text(
        "from pbss_engine.metric import MetricField\n"
        "class Tilt:\n"
        "    name = 'tilt'\n"
        "    description = 'the end pose quaternion w'\n"
        "    fields = (MetricField('w', '', 'quaternion w of the last pose'),)\n"
        "    def compute(self, trajectory, context):\n"
        "        return {'w': float(trajectory.poses[-1, 3])}\n")
    info = tmp_path / "pbss_tilt_metric-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: pbss-tilt-metric\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[pbss.metrics]\ntilt = pbss_tilt_metric:Tilt\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert registered_metrics()["tilt"].description == "the end pose quaternion w"
    from pbss_engine.cli import main

    assert main(["metrics", "--json"]) == 0
    listed = {m["name"]: m for m in json.loads(capsys.readouterr().out)}
    assert listed["tilt"]["fields"] == [{"name": "w", "unit": "", "description": "quaternion w of the last pose"}]
    assert "hold_slip" in listed
    sys.modules.pop("pbss_tilt_metric", None)


# -- a metric written here, end to end ----------------------------------------------------------------


class EndHeight:
    """Written the way docs/metrics.md shows: one class, registered, nothing else edited."""

    name = "end_height"
    description = "where the object ended along g_ref's z, and how many records the trial kept"
    fields = (MetricField("z_mm", "mm", "z of the object's origin in g_ref at the last record"),
              MetricField("records", "", "records the trial kept"))

    def compute(self, trajectory: Trajectory, context: MetricContext) -> Mapping[str, float | None]:
        if not len(trajectory.poses):
            return {"z_mm": None, "records": 0.0}
        return {"z_mm": 1000.0 * float(trajectory.poses[-1, 2]), "records": float(len(trajectory.poses))}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path) -> Iterator[dict[str, Path]]:
    """The same tiny run twice: without extra metrics, and with this file's and hold_slip."""
    base = tmp_path_factory.mktemp("metricx")
    mesh = base / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    over = {"object": str(mesh), "max_candidates": 4, "sampler.num_samples": 40, "workers": 1,
            "trial.gravity": "five"}
    register_metric(EndHeight)
    try:
        stages.run_pipeline(load_config(None, over), out=base / "plain", cache_dir=cache_dir)
        stages.run_pipeline(load_config(None, {**over, "metric.extra": ["end_height", "hold_slip"]}),
                              out=base / "root" / "extra", cache_dir=cache_dir)
        yield {"plain": base / "plain", "extra": base / "root" / "extra"}
    finally:
        unregister_metric("end_height")


def strip_metrics(doc: dict[str, object]) -> dict[str, object]:
    """results.json as a run without extra metrics writes it."""
    def walk(x: object) -> object:
        if isinstance(x, dict):
            return {k: walk(v) for k, v in x.items() if k not in ("metrics", "extra_metrics", "extra")}
        if isinstance(x, list):
            return [walk(v) for v in x]
        return x
    return walk(doc)  # type: ignore[return-value]


@pytest.mark.slow
def test_extra_metrics_add_to_results_json_and_change_nothing_else(runs: dict[str, Path]) -> None:
    plain, extra = runs["plain"], runs["extra"]
    doc = json.loads((extra / "results.json").read_text())
    assert doc["metric"]["extra"] == ["end_height", "hold_slip"]
    assert doc["extra_metrics"]["end_height"]["fields"]["z_mm"] == {
        "unit": "mm", "description": "z of the object's origin in g_ref at the last record"}
    assert list(doc["extra_metrics"]) == ["end_height", "hold_slip"]
    from pbss_engine.io.trajectories import load_trajectories

    trajs = {(t.candidate_id, t.gravity_id): t for t in load_trajectories(extra / "trajectories.npz")}
    for c in doc["candidates"]:
        for g in c["per_gravity"]:
            t = trajs[(c["id"], g["gravity_id"])]
            assert g["metrics"]["end_height"] == {"z_mm": 1000.0 * float(t.poses[-1, 2]), "records": len(t.poses)}
            assert set(g["metrics"]["hold_slip"]) == {f.name for f in HoldSlip.fields}
        assert c["metrics"] == c["per_gravity"][c["worst_gravity"]]["metrics"]  # the worst direction's
    # labels, scores and every other byte are the plain run's
    assert json.dumps(strip_metrics(doc), indent=1).encode() == (plain / "results.json").read_bytes()
    for name in ("trajectories.npz", "candidates.json", "grasps.xml"):
        assert (plain / name).read_bytes() == (extra / name).read_bytes(), name
    p_run, e_run = (json.loads((f / "run.json").read_text()) for f in (plain, extra))
    assert "extra" not in p_run["config"]["metric"] and "extra" not in json.loads((plain / "config.json").read_text())["metric"]
    assert p_run["config_digest"] != e_run["config_digest"]  # a finished plain run is not this one
    assert p_run["config_digest"] == pipeline.config_digest(load_config(None, {**p_run["config"], "out": ""}))


@pytest.mark.slow
def test_extra_metrics_in_grasps_npz_and_h5(runs: dict[str, Path]) -> None:
    extra = runs["extra"]
    res = {c["id"]: c for c in json.loads((extra / "results.json").read_text())["candidates"]}
    z = np.load(extra / "grasps.npz")
    assert z["end_height.z_mm"].shape == z["score"].shape and "hold_slip.slip_mm" in z.files
    for i, gid in enumerate(z["id"]):
        assert z["end_height.z_mm"][i] == res[str(gid)]["metrics"]["end_height"]["z_mm"]
    assert not any("." in k for k in np.load(runs["plain"] / "grasps.npz").files)
    with h5py.File(extra / "grasps.h5") as f:
        ds = f["grasps/qualities/end_height/z_mm"]
        assert ds.attrs["unit"] == "mm" and ds.shape == (len(f["grasps/transforms"]),)
        ids = [x.decode() for x in f["grasps/pbss/id"][()]]
        for i, gid in enumerate(ids):
            want = res[gid]["metrics"]["end_height"]["z_mm"] if gid in res else None
            assert (np.isnan(ds[i]) and want is None) or ds[i] == want
    with h5py.File(runs["plain"] / "grasps.h5") as f:
        assert list(f["grasps/qualities"]) == ["pbss"]


@pytest.mark.slow
def test_extra_metrics_in_the_export_formats(runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_engine.io.interchange import export_run

    res = json.loads((runs["extra"] / "results.json").read_text())["candidates"]
    h5 = export_run(runs["extra"], "acronym", tmp_path / "a.h5")
    with h5py.File(h5) as f:
        np.testing.assert_array_equal(f["grasps/qualities/end_height/z_mm"][()],
                                      [c["metrics"]["end_height"]["z_mm"] for c in res])
        assert f["grasps/qualities/hold_slip/slip_mm"].attrs["unit"] == "mm"
    doc = json.loads(export_run(runs["extra"], "graspgen", tmp_path / "g.json").read_text())
    col = doc["pbss"]["metrics"]["end_height"]["records"]
    assert col["unit"] == "" and col["values"] == [c["metrics"]["end_height"]["records"] for c in res]
    plain = json.loads(export_run(runs["plain"], "mgg", tmp_path / "m.json").read_text())
    assert "metrics" not in plain["pbss"]


@pytest.mark.slow
def test_extra_metrics_in_the_app_api(runs: dict[str, Path]) -> None:
    from pbss_viz.app_server import AppServer

    res = {c["id"]: c for c in json.loads((runs["extra"] / "results.json").read_text())["candidates"]}
    with AppServer([runs["extra"].parent]) as s:
        def get(path: str) -> dict[str, object]:
            conn = http.client.HTTPConnection("127.0.0.1", s.port, timeout=30)
            try:
                conn.request("GET", path)
                r = conn.getresponse()
                assert r.status == 200
                return json.loads(r.read())  # type: ignore[no-any-return]
            finally:
                conn.close()

        rows = get("/api/runs/extra/trials")["trials"]
        cols = get("/api/runs/extra/trials?format=columns")["columns"]
    assert rows
    for r in rows:  # type: ignore[attr-defined]
        assert r["metrics"] == res[r["id"]]["per_gravity"][r["gravity_id"]]["metrics"]
    by_key = {c["key"]: c for c in cols["extra"]}  # type: ignore[index]
    assert list(by_key)[:2] == ["end_height.z_mm", "end_height.records"]
    assert by_key["hold_slip.slip_mm"]["unit"] == "mm" and by_key["end_height.z_mm"]["metric"] == "end_height"
    assert by_key["end_height.z_mm"]["values"] == [r["metrics"]["end_height"]["z_mm"] for r in rows]  # type: ignore[attr-defined]


@pytest.mark.slow
def test_plain_runs_show_no_extra_columns(runs: dict[str, Path]) -> None:
    from pbss_viz.app_data import index_run

    idx = index_run(runs["plain"])
    assert idx.extra == [] and idx.columns()["extra"] == [] and all("metrics" not in r for r in idx.rows())


@pytest.mark.slow
def test_rescore_computes_an_extra_metric_on_a_saved_run(runs: dict[str, Path], tmp_path: Path) -> None:
    """A run saved without it gets it from its trajectories, without simulating."""
    import shutil

    from pbss_engine.cli import main

    run = tmp_path / "plain"
    shutil.copytree(runs["plain"], run)
    assert main(["rescore", str(run), "--extra-metric", "hold_slip", "--json"]) == 0
    doc = json.loads((run / "rescored" / "results.json").read_text())
    want = json.loads((runs["extra"] / "results.json").read_text())
    assert [c["metrics"]["hold_slip"] for c in doc["candidates"]] == [c["metrics"]["hold_slip"] for c in want["candidates"]]
    assert main(["rescore", str(run), "--extra-metric", "nope"]) == 2


def test_the_docs_example_is_a_working_metric() -> None:
    """docs/metrics.md's "write one" code, run as it stands: it follows the protocol and computes."""
    import re

    text = (Path(__file__).resolve().parents[1] / "docs" / "metrics.md").read_text()
    code = re.search(r"```python\n(# my_metrics.py\n.*?)```", text, re.S)
    assert code is not None
    ns: dict[str, object] = {}
    exec(compile(code.group(1), "docs/metrics.md", "exec"), ns)  # noqa: S102
    trial = TrialConfig()
    forces = np.zeros((trial.nrecord, 3))
    forces[-1, 2] = 3.5
    contacts = np.zeros((trial.nrecord, 3), np.int16)
    contacts[-1, 2] = 2
    m = register_metric(ns["PalmTouch"])  # type: ignore[arg-type]
    try:
        from pbss_engine.metric import resolve_metrics

        extra = resolve_metrics(["palm_touch"], trial=trial, physics=PhysicsConfig())
        assert extra is not None and m.name == "palm_touch"
        got = extra.compute(trajectory(trial, forces=forces, contacts=contacts))
        assert got == {"palm_touch": {"touching": 1.0, "force_n": 3.5}}
        assert extra.compute(trajectory(trial, n=0)) == {"palm_touch": {"touching": None, "force_n": None}}
    finally:
        unregister_metric("palm_touch")


class Broken:
    name = "broken"
    description = "a metric with a bug"
    fields = (MetricField("x", "", "nothing"),)

    def compute(self, trajectory: Trajectory, context: MetricContext) -> Mapping[str, float | None]:
        return {"x": 1.0 / 0}


@pytest.mark.slow
def test_a_failing_metric_is_one_line_and_loses_no_trial(tmp_path: Path, cache_dir: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A metric that raises stops the run with one line naming it; the simulated trials stay in
    parts/, and the run started again with the metric fixed resumes from them."""
    from pbss_engine.cli import main

    mesh = tmp_path / "box.obj"
    trimesh.creation.box((0.04, 0.03, 0.05)).export(mesh)
    argv = ["run", str(mesh), "--max-candidates", "3", "--samples", "40", "--workers", "1", "--quiet",
            "--extra-metric", "broken", "--out", str(tmp_path / "run"), "--cache", str(cache_dir)]
    register_metric(Broken)
    try:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "metric 'broken' failed on trial" in err and "ZeroDivisionError" in err
        assert list((tmp_path / "run" / "parts").glob("part_*.npz")) and not (tmp_path / "run" / "run.json").exists()
        fixed = type("Fixed", (Broken,), {"compute": lambda self, t, c: {"x": 1.0}})
        register_metric(fixed)
        assert main(argv) == 0
    finally:
        unregister_metric("broken")
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["resumed_candidates"] == 3 and run["trials"] == 3
    doc = json.loads((tmp_path / "run" / "results.json").read_text())
    assert [c["metrics"] for c in doc["candidates"]] == [{"broken": {"x": 1.0}}] * 3
