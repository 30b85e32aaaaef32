"""pbss_viz logging: rerun .rrd and MCAP read back, quaternion order, threshold sweep, live-mode controls.

The small real run (a 4 cm box, 12 candidates) is built once per session by :func:`viz_run`
(shared with the other ``test_viz_*`` modules through :func:`build_runs`).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_CACHE: dict[str, Path] = {}


def build_runs(base: Path) -> dict[str, Path]:
    """A real run and a hand-labelled copy with one good, one fall and one discovered trial.

    The copy keeps the real run's states (for rendering) and changes only what the metric reads:
    one trajectory is marked fallen, another gets poses that drift 1.2 mm per interval in the first
    half and rest in the second (the paper's "discovered": the object settled into a new grasp).
    """
    if _CACHE:
        return dict(_CACHE)
    import shutil

    import trimesh

    from pbss_engine.config import load_config
    from pbss_engine.io.trajectories import load_trajectories, save_trajectories
    from pbss_engine.orchestration.stages import run_pipeline

    mesh = base / "box.obj"
    trimesh.creation.box((0.04, 0.04, 0.04)).export(mesh)
    cfg = load_config(None, {"object": str(mesh), "gripper": "franka_hand", "max_candidates": 12,
                             "sampler.num_samples": 60})
    run = base / "run"
    run_pipeline(cfg, out=run, cache_dir=base / "cache")
    labelled = base / "labelled"
    shutil.copytree(run, labelled)
    trajs = load_trajectories(labelled / "trajectories.npz")
    keep = trajs[:3]
    fallen = replace(keep[1], fell=True)
    p = keep[2].poses.copy()
    half = (len(p) - 1) // 2
    for i in range(1, len(p)):
        p[i, 0] = p[i - 1, 0] + (0.0012 if i <= half else 0.0)
    discovered = replace(keep[2], poses=p, fell=False)
    save_trajectories(labelled / "trajectories.npz", [keep[0], fallen, discovered])
    _CACHE.update(run=run, labelled=labelled)
    return dict(_CACHE)


@pytest.fixture(scope="session")
def viz_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_runs(tmp_path_factory.mktemp("viz"))


def _rows(path: Path) -> tuple[Counter[str], Counter[str], dict[str, set[str]]]:
    """(temporal rows per entity, static rows per entity, timelines per entity) of an .rrd."""
    from rerun.chunk import RrdReader

    temporal: Counter[str] = Counter()
    static: Counter[str] = Counter()
    timelines: dict[str, set[str]] = {}
    for ch in RrdReader(path).stream():
        (static if ch.is_static else temporal)[ch.entity_path] += ch.num_rows
        timelines.setdefault(ch.entity_path, set()).update(ch.timeline_names)
    return temporal, static, timelines


# -- quaternions ----------------------------------------------------------------------------


def test_quaternion_wxyz_to_xyzw_matches_rotation() -> None:
    from scipy.spatial.transform import Rotation

    from pbss_engine.transforms import quat_to_mat, wxyz_to_xyzw, xyzw_to_wxyz

    rng = np.random.default_rng(5)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    xyzw = wxyz_to_xyzw(q)
    assert np.allclose(xyzw[:, 3], q[:, 0]) and np.allclose(xyzw[:, :3], q[:, 1:])
    assert np.allclose(xyzw_to_wxyz(xyzw), q)
    # scipy takes xyzw, as rerun and Foxglove do: the converted quaternion is the same rotation
    assert np.allclose(Rotation.from_quat(xyzw).as_matrix(), quat_to_mat(q), atol=1e-12)
    # 90° about +Z: wxyz (c, 0, 0, s) → xyzw (0, 0, s, c)
    c = np.sqrt(0.5)
    assert np.allclose(wxyz_to_xyzw(np.array([c, 0, 0, c])), [0, 0, c, c])


# -- rerun ----------------------------------------------------------------------------------


def test_rrd_of_a_run_reads_back(viz_runs: dict[str, Path], tmp_path: Path) -> None:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    from pbss_viz.replay import load_replay
    from pbss_viz.rerun_log import save_rrd

    replay = load_replay(viz_runs["run"])
    out = save_rrd(replay, tmp_path / "run.rrd")
    temporal, static, timelines = _rows(out)
    assert len(RrdReader(out).blueprints()) == 1
    for path in ("/world/object/visual", "/world/object/hulls/hull_000", "/world/gripper/g_ref/palm",
                 "/world/gripper/left_finger/left_pad", "/run/counts", "/run/score_histogram", "/run/thresholds"):
        assert static[path] >= 1, path
    assert temporal["/status"] == len(replay.trials)
    nq = sum(len(t.trajectory.qpos) for t in replay.trials)
    for body in ("/world/object", "/world/gripper/g_ref", "/world/gripper/left_finger", "/world/gripper/right_finger"):
        assert temporal[body] == nq, body
    assert temporal["/world/contacts"] == nq and temporal["/world/contacts/forces"] == nq
    for t in replay.trials:
        base = f"/trials/{t.outcome.value}/{t.candidate.id}/g{t.trajectory.gravity_id}"
        n = len(t.trajectory.poses)
        for leaf in ("object", "score", "movement/translation", "movement/rotation", "forces/left", "forces/right",
                     "forces/palm", "contacts/left"):
            assert temporal[f"{base}/{leaf}"] == n, leaf
        assert temporal[f"{base}/final_score"] == 1 and temporal[f"{base}/outcome"] == 1
        assert {"sim_time", "replay", "trial"} <= timelines[f"{base}/score"]
    assert "sim_time" not in timelines["/world/object"]
    # the recorded poses went in as xyzw, in order
    t0 = replay.trials[0]
    want = t0.trajectory.poses[:, [4, 5, 6, 3]]
    for ch in RrdReader(out).stream():
        if ch.entity_path == f"/trials/{t0.outcome.value}/{t0.key}/object" and not ch.is_static:
            rb = ch.to_record_batch()
            col = next(c for c in rb.schema.names if c.endswith("quaternion"))
            got = np.array(pa.array(rb.column(col)).flatten().to_pylist(), float).reshape(-1, 4)
            assert np.allclose(got, want, atol=1e-6)
            break
    else:
        pytest.fail("no trial object chunk")


def _blueprint_views(path: Path) -> list[dict[str, object]]:
    """Every view of an .rrd's blueprint: display_name, space_origin, query, visible (legend), …"""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    views: dict[str, dict[str, object]] = {}
    for bp in reader.blueprints():
        for ch in reader.stream(store=bp):
            parts = ch.entity_path.strip("/").split("/")
            if parts[0] != "view":
                continue
            rb = ch.to_record_batch()
            view = views.setdefault(parts[1], {})
            for name in rb.schema.names:
                if ":" in name:
                    value = pa.array(rb.column(name)).to_pylist()[-1]
                    view[name.split(":", 1)[1]] = value[0] if isinstance(value, list) and len(value) == 1 else value
    return list(views.values())


def _column(path: Path, entity: str, suffix: str) -> list[object]:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: list[object] = []
    for ch in RrdReader(path).stream():
        if ch.entity_path == entity and not ch.is_static:
            rb = ch.to_record_batch()
            col = next(c for c in rb.schema.names if c.endswith(suffix))
            out += [v[0] if isinstance(v, list) else v for v in pa.array(rb.column(col)).to_pylist()]
    return out


def test_rrd_names_outcomes_draws_thresholds_and_legends(viz_runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_viz.replay import load_replay
    from pbss_viz.rerun_log import save_rrd

    replay = load_replay(viz_runs["labelled"])  # good, fall, discovered
    out = save_rrd(replay, tmp_path / "run.rrd")
    temporal, static, _ = _rows(out)
    m = replay.metric
    levels = {}
    for t in replay.trials:
        base = f"/trials/{t.outcome.value}/{t.key}"
        assert temporal[f"{base}/score"] == len(t.trajectory.poses)
        levels[t.outcome.value] = _column(out, f"{base}/outcome", "level")
    assert levels == {"good": ["INFO"], "fall": ["WARN"], "discovered": ["INFO"]}  # a failed grasp is no error
    assert not [p for p in temporal if p.startswith("/trials/") and p.split("/")[2] not in ("good", "fall", "discovered")]
    # a threshold line: two points (start, end) per trial, at the threshold's value
    for name in ("pos_th", "rot_th", "threshold", "discovered_threshold"):
        vals = _column(out, f"/run/thresholds/{name}", "scalars")
        assert vals == [getattr(m, name)] * (2 * len(replay.trials)), name
        assert static[f"/run/thresholds/{name}"] >= 1  # its style: name and colour
    views = {str(v["display_name"]): v for v in _blueprint_views(out)}
    plots = [v for v in views.values() if v["class_identifier"] == "TimeSeries"]
    assert len(plots) == 4 and all(v["visible"] is True for v in plots)  # legends shown
    trans = views["translation per interval [m] (pos_th 1 mm)"]
    assert "+ /run/thresholds/pos_th" in trans["query"]  # type: ignore[operator]
    assert f"+ /trials/fall/{replay.trials[1].key}/movement/translation" in trans["query"]  # type: ignore[operator]
    score = views["score (threshold 0.9, discovered 0.95)"]
    assert {"+ /run/thresholds/threshold", "+ /run/thresholds/discovered_threshold"} <= set(score["query"])  # type: ignore[arg-type]
    assert views["thresholds"]["space_origin"] == "/run/thresholds"
    assert any("| pos_th | 0.001 | m |" in text for text in _static_text(out, "/run/thresholds"))


def _static_text(path: Path, entity: str) -> list[str]:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out = []
    for ch in RrdReader(path).stream():
        if ch.entity_path == entity and ch.is_static:
            rb = ch.to_record_batch()
            for c in rb.schema.names:
                if c.endswith("text"):
                    out += [v[0] if isinstance(v, list) else v for v in pa.array(rb.column(c)).to_pylist()]
    assert out, f"no static text at {entity}"
    return out


def test_observers_log_a_run_as_it_goes(tmp_path: Path, viz_runs: dict[str, Path]) -> None:
    from mcap.reader import make_reader

    from pbss_engine.orchestration.run_folder import FanoutObserver, load_run
    from pbss_engine.orchestration.stages import run_pipeline
    from pbss_viz.mcap_log import McapObserver
    from pbss_viz.rerun_log import RerunObserver

    cfg = load_run(viz_runs["run"]).config
    obs = FanoutObserver([RerunObserver(tmp_path / "live.rrd"), McapObserver(tmp_path / "live.mcap")])
    summary = run_pipeline(replace(cfg, max_candidates=4), out=tmp_path / "run", cache_dir=viz_runs["run"].parent / "cache",
                           observer=obs)
    temporal, static, _ = _rows(tmp_path / "live.rrd")
    scores = [p for p in temporal if p.endswith("/final_score")]
    assert len(scores) == summary.trials == 4
    assert static["/run/counts"] == 1
    # the layout, re-sent as outcomes become known, ends up naming every trial's own path
    queried = {q for v in _blueprint_views(tmp_path / "live.rrd") if v["class_identifier"] == "TimeSeries"
               for q in v["query"]}  # type: ignore[attr-defined]
    assert {f"+ {p.removesuffix('/final_score')}/score" for p in scores} <= queried
    with (tmp_path / "live.mcap").open("rb") as f:
        s = make_reader(f).get_summary()
    assert s is not None and s.statistics is not None
    counts = {c.topic: s.statistics.channel_message_counts[c.id] for c in s.channels.values()}
    assert counts["/trial/outcome"] == 4 and counts["/run/summary"] == 1 and counts["/log"] == 4
    assert (tmp_path / "live.layout.json").is_file()


# -- MCAP -----------------------------------------------------------------------------------


def test_mcap_of_a_run_reads_back(viz_runs: dict[str, Path], tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from pbss_viz.mcap_log import TOPICS, write_mcap
    from pbss_viz.replay import load_replay

    replay = load_replay(viz_runs["labelled"])
    out = write_mcap(replay, tmp_path / "run.mcap")
    with out.open("rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None
        chans = {c.topic: c for c in s.channels.values()}
        assert set(chans) == set(TOPICS)
        schema = {t: s.schemas[c.schema_id].name for t, c in chans.items()}
        assert schema["/tf"] == "foxglove.FrameTransform"
        assert schema["/scene"] == schema["/contacts"] == schema["/trial/label"] == "foxglove.SceneUpdate"
        assert schema["/metric/pose"] == "foxglove.PoseInFrame"
        for t in ("/metric/score", "/trial/forces", "/trial/outcome", "/run/summary"):
            assert chans[t].message_encoding == "json" and s.schemas[chans[t].schema_id].encoding == "jsonschema"
        count = {t: s.statistics.channel_message_counts[c.id] for t, c in chans.items()}
        nposes = sum(len(t.trajectory.poses) for t in replay.trials)
        nq = sum(len(t.trajectory.qpos) for t in replay.trials)
        assert count["/metric/pose"] == count["/metric/score"] == count["/trial/forces"] == nposes
        assert count["/tf"] == nq * 4  # object, g_ref, two fingers
        assert count["/trial/outcome"] == count["/trial/label"] == count["/log"] == len(replay.trials)
        assert schema["/log"] == "foxglove.Log"
        assert count["/scene"] == 1 and count["/contacts"] == nq
        outcomes = [json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/trial/outcome"])]
    assert [o["outcome"] for o in outcomes] == ["good", "fall", "discovered"]
    assert outcomes[0]["color"] == "#28c83c"
    assert [o["entity"] for o in outcomes] == [f"trials/{t.outcome.value}/{t.key}" for t in replay.trials]


def _protobuf_fields(data: bytes) -> dict[int, object]:
    """Top-level fields of a protobuf message (varints as int, length-delimited as bytes): enough
    to read foxglove.Log (2 level, 3 message, 4 name) without a protobuf runtime."""
    out: dict[int, object] = {}
    i = 0

    def varint() -> int:
        nonlocal i
        shift = value = 0
        while True:
            b = data[i]
            i += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if b < 0x80:
                return value

    while i < len(data):
        key = varint()
        field, wire = key >> 3, key & 7
        if wire == 0:
            out[field] = varint()
        elif wire == 2:
            n = varint()
            out[field] = data[i : i + n]
            i += n
        else:  # fixed 64 / 32 bit: not in foxglove.Log
            i += 8 if wire == 1 else 4
    return out


def test_mcap_logs_levels_thresholds_and_ships_a_layout(viz_runs: dict[str, Path], tmp_path: Path) -> None:
    from foxglove.messages import LogLevel
    from mcap.reader import make_reader

    from pbss_viz.mcap_log import SCHEMAS, TOPICS, layout_path, write_mcap
    from pbss_viz.replay import load_replay

    replay = load_replay(viz_runs["labelled"])  # good, fall, discovered
    out = write_mcap(replay, tmp_path / "run.mcap")
    m = replay.metric
    with out.open("rb") as f:
        reader = make_reader(f)
        logs = [_protobuf_fields(msg.data) for _, _, msg in reader.iter_messages(topics=["/log"])]
    with out.open("rb") as f:
        scores = [json.loads(msg.data) for _, _, msg in make_reader(f).iter_messages(topics=["/metric/score"])]
    levels = [int(LogLevel.Info), int(LogLevel.Warning), int(LogLevel.Info)]
    assert [lg[2] for lg in logs] == levels  # the fall is a warning, not an error
    assert [lg[4].decode() for lg in logs] == [f"trials/{t.outcome.value}/{t.key}" for t in replay.trials]  # type: ignore[attr-defined]
    text = logs[1][3].decode()  # type: ignore[attr-defined]
    assert "fell" in text and replay.trials[1].key in text
    assert {s["outcome"] for s in scores} == {"good", "fall", "discovered"}
    assert all(s["pos_th"] == m.pos_th and s["rot_th"] == m.rot_th and s["threshold"] == m.threshold for s in scores)

    layout = json.loads(layout_path(out).read_text())
    assert layout_path(out) == tmp_path / "run.layout.json"
    panels = layout["configById"]

    def leaves(node: object) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])  # type: ignore[index]

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, none missing
    plots = {k: v for k, v in panels.items() if k.startswith("Plot!")}
    assert len(plots) == 4 and all(v["showLegend"] for v in plots.values())
    for cfg in plots.values():  # every plotted path names a topic and a field the file has
        for path in cfg["paths"]:
            topic = path["value"].split("{")[0].split(".")[0]
            field = path["value"].rsplit(".", 1)[1]
            assert topic in TOPICS and field in SCHEMAS[topic]["properties"], path["value"]
    trans = [p["value"] for p in plots["Plot!translation"]["paths"]]
    assert '/metric/score{outcome=="fall"}.translation' in trans and "/metric/score.pos_th" in trans
    assert "pos_th 1 mm" in plots["Plot!translation"]["foxglovePanelTitle"]
    assert "/metric/score.threshold" in [p["value"] for p in plots["Plot!score"]["paths"]]
    assert panels["RawMessages!thresholds"]["topicPath"] == "/run/summary.metric"
    assert panels["RosOut!pbss"]["topicToRender"] == "/log"


@pytest.mark.slow
def test_engine_imports_no_viz() -> None:
    code = ("import sys, pbss_engine, pbss_engine.orchestration.run_folder, pbss_engine.cli, pbss_engine.trials.runner; "
            "bad = [m for m in ('rerun', 'meshcat', 'foxglove', 'pbss_viz', 'mcap') if m in sys.modules]; "
            "sys.exit(f'engine imported {bad}' if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr + r.stdout


# -- selection and thresholds ---------------------------------------------------------------


def test_select_trials(viz_runs: dict[str, Path]) -> None:
    from pbss_engine.errors import InputError
    from pbss_viz.replay import load_replay, select_trials

    replay = load_replay(viz_runs["labelled"])
    assert [t.outcome.value for t in select_trials(replay.trials, "failed")] == ["fall"]
    assert [t.outcome.value for t in select_trials(replay.trials, "discovered")] == ["discovered"]
    assert len(select_trials(replay.trials, "all")) == 3
    key = replay.trials[0].key
    assert [t.key for t in select_trials(replay.trials, key)] == [key]
    with pytest.raises(InputError, match="no trial 'nope'"):
        select_trials(replay.trials, "nope")


def test_threshold_sweep_counts_changes(viz_runs: dict[str, Path], tmp_path: Path) -> None:
    import csv

    from pbss_viz import thresholds as th
    from pbss_viz.replay import load_replay

    replay = load_replay(viz_runs["labelled"])
    rows = th.sweep(replay, points=5)
    assert {r.param for r in rows} == set(th.PARAMS)
    for r in rows:
        assert sum(r.counts.values()) == len(replay.results)
        if r.baseline:
            assert r.changed == 0
    # a threshold far below the run's: the discovered trial's candidate turns good
    low = [r for r in rows if r.param == "threshold" and r.value == 0.5][0]
    assert low.changed >= 1 and low.counts["discovered"] == 0
    # pos_th ×8: the drifting trial (0.6 mm mean movement per interval) scores good
    big = max((r for r in rows if r.param == "pos_th"), key=lambda r: r.value)
    assert big.counts["good"] == 2
    csv_path = th.write_table(rows, tmp_path / "t.csv")
    table = list(csv.DictReader(csv_path.open()))
    assert len(table) == len(rows) and set(table[0]) >= {"param", "value", "good", "changed"}
    png = th.plot(rows, tmp_path / "t.png")
    import imageio.v2 as imageio

    img = imageio.imread(png)
    assert img.shape[0] > 200 and img.std() > 5


def test_thresholds_command_relogs_new_colours(viz_runs: dict[str, Path], tmp_path: Path) -> None:
    from pbss_engine.cli import main

    assert main(["thresholds", str(viz_runs["labelled"]), "--points", "3", "--out", str(tmp_path),
                 "--threshold", "0.5", "--relog"]) == 0
    assert (tmp_path / "thresholds.png").stat().st_size > 1000
    temporal, _, _ = _rows(tmp_path / "rescored.rrd")
    assert sum(1 for p in temporal if p.endswith("/outcome")) == 3


# -- interactive controls (no browser) ------------------------------------------------------


def test_controller_pause_step_skip_jump() -> None:
    from pbss_engine.errors import InputError
    from pbss_viz.interactive import Controller

    c = Controller(["a", "b", "c"], paused=True)
    c.control("step", steps=2)
    assert c.gate() == "go" and c.gate() == "go"
    done: list[str] = []
    th = threading.Thread(target=lambda: done.append(c.gate()))
    th.start()
    th.join(0.4)
    assert th.is_alive()  # paused with no steps left: blocks
    c.control("resume")
    th.join(2)
    assert done == ["go"]
    c.control("jump", candidate_id="c")
    assert c.gate() == "abort" and c.take_abort() == (False, 2, False)
    c.control("skip")
    assert c.gate() == "abort" and c.take_abort() == (True, None, False)
    with pytest.raises(InputError, match="no candidate 'zz'"):
        c.control("jump", candidate_id="zz")
    with pytest.raises(InputError, match="unknown action"):
        c.control("fly")


def test_session_runs_skips_and_jumps(viz_runs: dict[str, Path]) -> None:
    from pbss_viz.interactive import Controller, InteractiveSession
    from pbss_viz.replay import load_replay

    replay = load_replay(viz_runs["run"])
    cands = replay.candidates[:3]
    c = Controller([x.id for x in cands], speed=50.0)
    seen: list[dict[str, object]] = []

    def on_trial(rec: dict[str, object]) -> None:
        seen.append(rec)
        if len(seen) == 1:
            c.control("jump", candidate_id=cands[2].id)  # takes effect in the next trial's first step

    s = InteractiveSession(replay.scene, replay.config.trial, replay.metric, cands, c, on_trial=on_trial)
    recs = s.run()
    assert [r["id"] for r in recs] == [cands[0].id, cands[1].id, cands[2].id]
    assert recs[0]["outcome"] == "good" and recs[1]["outcome"] == "skipped" and recs[2]["outcome"] == "good"
    assert recs[2]["score"] == pytest.approx(replay.results[2].score, abs=1e-4)
