"""``pbss app``'s API over real run folders: the run list (finished, being written, damaged, a batch
dataset), the trials table, re-labelling bit-identical to ``score_candidates``, replay payloads,
compare, save-as-config / apply, and bad input answered with 404/400 and one line."""

from __future__ import annotations

import http.client
import json
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_viz_logging import build_runs

from pbss_engine.metric import MetricConfig


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recordings folder: a real run, its hand-labelled copy, a run being written, a damaged run
    and a batch dataset of one object."""
    runs = build_runs(tmp_path_factory.mktemp("viz"))
    root = tmp_path_factory.mktemp("recordings")
    shutil.copytree(runs["run"], root / "box")
    shutil.copytree(runs["labelled"], root / "labelled")
    part = root / "writing"
    (part / "parts").mkdir(parents=True)
    shutil.copy(runs["run"] / "candidates.json", part / "candidates.json")
    (part / "parts" / "progress.json").write_text('{"config_digest": "x"}')
    from pbss_engine.io.trajectories import load_trajectories, save_trajectories

    save_trajectories(part / "parts" / "part_00000.npz", load_trajectories(runs["run"] / "trajectories.npz")[:4])
    from pbss_engine.cli import main

    # `pbss eval` on one run: per-grasp off-centring and survivors (per_grasp.json) for the table and map
    assert main(["eval", str(root / "box"), "--out", str(root / "box" / "eval"), "--robust-max", "4", "--no-plots",
                 "--cache", str(runs["run"].parent / "cache")]) == 0
    bad = root / "damaged"
    bad.mkdir()
    (bad / "run.json").write_text("{not json")
    ds = root / "batch"
    shutil.copytree(runs["run"], ds / "box")
    (ds / "dataset.json").write_text(json.dumps({"objects": [{"name": "box", "status": "done"},
                                                             {"name": "blob", "status": "failed", "error": "no grasp"}]}))
    return root


@pytest.fixture(scope="module")
def server(served: Path) -> Iterator[object]:
    from pbss_viz.app_server import AppServer

    with AppServer([served]) as s:
        yield s


def call(server: object, path: str, body: dict[str, object] | None = None,
         headers: dict[str, str] | None = None) -> tuple[int, dict[str, object]]:
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)  # type: ignore[attr-defined]
    try:
        h = {"Content-Type": "application/json"} if body is not None else {}
        h.update(headers or {})
        conn.request("GET" if body is None else "POST", path, None if body is None else json.dumps(body), h)
        r = conn.getresponse()
        return r.status, json.loads(r.read() or b"{}")
    finally:
        conn.close()


def test_runs_lists_finished_running_damaged_and_datasets(server: object) -> None:
    status, r = call(server, "/api/runs")
    assert status == 200
    by = {x["run"]: x for x in r["runs"]}  # type: ignore[union-attr]
    assert set(by) == {"box", "labelled", "writing", "damaged", "batch/box"}
    assert by["box"]["status"] == "done" and by["box"]["counts"]["good"] == 12 and by["box"]["gripper"] == "franka_hand"
    assert by["box"]["config_digest"] and by["box"]["candidates"] == 12
    assert by["box"]["validated"] is None  # a run of PBSS's own candidates
    assert by["writing"]["status"] == "running" and by["writing"]["trials"] == 4 and by["writing"]["candidates"] == 12
    assert by["damaged"]["status"] == "damaged" and "run.json" in by["damaged"]["error"]
    assert by["batch/box"]["dataset"] == "batch"
    (ds,) = r["datasets"]  # type: ignore[misc]
    assert ds["objects"] == 2 and ds["done"] == 1 and ds["failed"][0]["error"] == "no grasp"


def test_a_run_being_written_updates_live(server: object, served: Path) -> None:
    from pbss_engine.io.trajectories import load_trajectories, save_trajectories

    before = {x["run"]: x for x in call(server, "/api/runs")[1]["runs"]}["writing"]  # type: ignore[union-attr]
    trajs = load_trajectories(served / "box" / "trajectories.npz")
    save_trajectories(served / "writing" / "parts" / "part_00001.npz", trajs[4:9])
    after = {x["run"]: x for x in call(server, "/api/runs")[1]["runs"]}["writing"]  # type: ignore[union-attr]
    assert before["trials"] == 4 and after["trials"] == 9 and after["candidates_done"] == 9
    assert sum(after["counts"].values()) == 9


def test_trials_rows_and_relabel_match_score_candidates(server: object, served: Path) -> None:
    from pbss_engine.orchestration.run_folder import load_run, score_candidates

    status, t = call(server, "/api/runs/labelled/trials")
    assert status == 200
    rows = t["trials"]
    assert len(rows) == 3 and {"id", "outcome", "score", "gravity_id", "mode", "st", "sr", "tm", "rm",  # type: ignore[arg-type]
                                "second_half", "width", "force_left"} <= set(rows[0])  # type: ignore[index]
    assert sorted(r["outcome"] for r in rows) == ["discovered", "fall", "good"]  # type: ignore[union-attr,index]
    assert "file_label" not in rows[0] and t["agreement"] is None  # type: ignore[index]  # not a validated run
    run = load_run(served / "labelled")
    for q, m in [("", MetricConfig()), ("pos_th=0.0003", MetricConfig(pos_th=0.0003)),
                 ("pos_th=0.002&rot_th=1e-5&threshold=0.8&discovered_threshold=0.9&w_t=0.7",
                  MetricConfig(pos_th=0.002, rot_th=1e-5, threshold=0.8, discovered_threshold=0.9, w_t=0.7, w_r=1 - 0.7))]:
        status, r = call(server, "/api/runs/labelled/relabel?" + q)
        assert status == 200, r
        ref = score_candidates(run.candidates, run.trajectories, m)
        counts = {o: 0 for o in ("fall", "bad", "good", "discovered", "unstable")}
        for c in ref:
            counts[c.outcome.value] += 1
        assert r["counts"] == counts, q
        saved = {c["id"]: c["outcome"] for c in json.loads((served / "labelled" / "results.json").read_text())["candidates"]}
        assert r["flipped_ids"] == [c.candidate_id for c in ref if saved[c.candidate_id] != c.outcome.value]
    # the page's column-wise form holds the same table
    cols = call(server, "/api/runs/labelled/trials?format=columns")[1]["columns"]
    k = cols["candidates"]  # type: ignore[index]
    for i, r in enumerate(rows):  # type: ignore[arg-type]
        j = cols["cand"][i]  # type: ignore[index]
        assert k["id"][j] == r["id"] and cols["outcomes"][cols["outcome_code"][i]] == r["outcome"]  # type: ignore[index]
        assert cols["score"][i] == r["score"] and cols["tm"][i] == r["tm"] and cols["rm2"][i] == r["rm2"]  # type: ignore[index]
        assert cols["forces"][i] == [r["force_left"], r["force_right"], r["force_palm"]]  # type: ignore[index]
        assert k["width"][j] == r["width"] and k["saved_outcome"][j] == r["saved_outcome"]  # type: ignore[index]
    assert call(server, "/api/runs/labelled/trials?format=xml")[0] == 400
    # the hand-labelled copy's results.json still holds the real run's labels: two candidates flipped
    assert call(server, "/api/runs/labelled/relabel")[1]["flipped_ids"] == [rows[1]["id"], rows[2]["id"]]  # type: ignore[index]


def test_each_trial_says_why_and_a_discovered_one_whether_confirmed(tmp_path: Path, cache_dir: Path) -> None:
    """A real run where most trials move (the demo mug, heavy and slippery): each row's reason and its
    numbers are results.json's, and a discovered candidate carries its confirmation link."""
    from pbss_engine.config import load_config
    from pbss_engine.mesh.demo import demo_object
    from pbss_engine.orchestration import stages
    from pbss_viz.app_data import index_run

    cfg = load_config(None, {"object": str(demo_object(tmp_path)), "max_candidates": 10, "workers": 1,
                             "physics.friction": 0.05, "physics.density": 3000.0})
    stages.run_pipeline(cfg, out=tmp_path / "run", cache_dir=cache_dir)
    res = {c["id"]: c for c in json.loads((tmp_path / "run" / "results.json").read_text())["candidates"]}
    rows = index_run(tmp_path / "run").rows()
    assert {r["reason"] for r in rows} - {None}, "no trial of the slippery mug failed"
    for r in rows:
        g = res[r["id"]]["per_gravity"][r["gravity_id"]]["reason"]
        assert r["reason"] == (g["reason"] or None) and r["finger_contacts_end"] == g["finger_contacts_end"]
        assert r["translation_mm"] == g["translation_mm"] and r["rotation_deg"] == g["rotation_deg"]
        assert ("confirmed" in r) == (r["candidate_outcome"] == "discovered")
        if "confirmed" in r:
            link = res[r["id"]]["confirmation"]
            assert r["confirmed"] == link["confirmed"] and r["why_not"] == link["why_not"]
    assert any("confirmed" in r for r in rows), "the slippery mug discovered nothing"


def test_relabel_is_exact_on_a_bigger_sweep(served: Path) -> None:
    """The vectorised re-label gives score_candidates' outcomes and scores bit for bit."""
    import numpy as np

    from pbss_engine.orchestration.run_folder import load_run, score_candidates
    from pbss_viz.app_data import index_run

    idx = index_run(served / "box")
    run = load_run(served / "box")
    for pos in np.geomspace(2e-5, 2e-3, 9):
        for rot in np.geomspace(1e-13, 1e-3, 7):
            m = MetricConfig(pos_th=float(pos), rot_th=float(rot), threshold=0.9)
            lab = idx.relabel(m)
            ref = score_candidates(run.candidates, run.trajectories, m)
            assert idx.candidate_outcomes(lab) == [r.outcome.value for r in ref]
            assert [float(lab["score"][w]) for w in lab["worst"]] == [r.score for r in ref]
            # the reason follows the thresholds as metric.explain gives it to score_candidates' results
            why = idx.reasons(lab["code"])
            assert [why[int(w)] for w in lab["worst"]] == [r.reason for r in ref]


def test_replay_scene_and_trial(server: object) -> None:
    rows = call(server, "/api/runs/box/trials")[1]["trials"]
    status, sc = call(server, "/api/runs/box/scene")
    assert status == 200 and "object" in sc["bodies"] and any(m["object"] for m in sc["meshes"])  # type: ignore[union-attr,index]
    key = rows[0]["key"]  # type: ignore[index]
    status, tr = call(server, f"/api/runs/box/replay?trial={key}")
    assert status == 200 and tr["key"] == key
    frames = tr["frames"]
    assert len(frames) == 51 and {f["phase"] for f in frames} == {"close", "release", "lift", "hold"}  # type: ignore[union-attr]
    nb = len(sc["bodies"])  # type: ignore[arg-type]
    assert all(len(f["poses"]) == 7 * nb for f in frames)  # type: ignore[union-attr]
    held = frames[-1]  # type: ignore[index]
    assert len(held["contacts"]) >= 6 and len(held["forces"]) == len(held["contacts"])
    z0 = frames[0]["poses"][7 * sc["bodies"].index("object") + 2]  # type: ignore[index,union-attr]
    z1 = held["poses"][7 * sc["bodies"].index("object") + 2]  # type: ignore[union-attr]
    assert z1 - z0 == pytest.approx(0.10, abs=0.005)  # the lift
    assert len(tr["records"]["score"]) == len(tr["records"]["t"]) == len(tr["records"]["forces"])  # type: ignore[index]


def test_compare_two_runs(server: object) -> None:
    status, c = call(server, "/api/compare?a=box&b=labelled")
    assert status == 200 and c["common"] == 3 and c["only_a"] == 9
    assert {d["id"] for d in c["differ"]} == set(call(server, "/api/runs/labelled/relabel")[1]["flipped_ids"])  # type: ignore[union-attr,arg-type]


def test_save_config_loads_with_the_cli_and_apply_writes_rescored(server: object, served: Path) -> None:
    from pbss_engine.config import load_config

    m = {"pos_th": 0.0004, "rot_th": 2e-4, "threshold": 0.85, "discovered_threshold": 0.9, "w_t": 0.6}
    status, r = call(server, "/api/runs/labelled/save-config", {"metric": m})
    assert status == 200, r
    cfg = load_config(r["written"])  # type: ignore[arg-type]
    assert cfg.metric.pos_th == 0.0004 and cfg.metric.w_r == pytest.approx(0.4) and cfg.metric.threshold == 0.85
    assert Path(str(r["written"])).parent == (served / "labelled" / "app").resolve()
    status, a = call(server, "/api/runs/labelled/apply", {"metric": m})
    assert status == 200, a
    res = json.loads((served / "labelled" / "rescored" / "results.json").read_text())
    assert res["metric"]["pos_th"] == 0.0004
    assert res["counts"] == call(server, "/api/runs/labelled/relabel?" + "&".join(f"{k}={v}" for k, v in m.items()))[1]["counts"]


@pytest.mark.parametrize(("path", "status", "words"), [
    ("/api/runs/nope/trials", 404, "no run 'nope'"),
    ("/api/runs/damaged/trials", 400, "damaged"),
    ("/api/runs/writing/trials", 400, "still being written"),
    ("/api/runs/box/relabel?pos_th=abc", 400, "not a number"),
    ("/api/runs/box/relabel?pos_th=-1", 400, "pos_th must be positive"),
    ("/api/runs/box/relabel?threshold=0.99&discovered_threshold=0.5", 400, "discovered_threshold"),
    ("/api/runs/box/relabel?bogus=1", 400, "unknown parameter 'bogus'"),
    ("/api/runs/box/replay?trial=zzz", 400, "not a trial key"),
    ("/api/runs/box/replay?trial=o0000000000/g0", 404, "no trial"),
    ("/api/runs/box/frobnicate", 404, "no API"),
    ("/api/compare?a=box", 400, "two runs"),
    ("/api/jobs/99", 404, "no export job"),
    ("/nothing.html", 404, "no page"),
])
def test_bad_input_is_one_line(server: object, path: str, status: int, words: str) -> None:
    got, body = call(server, path)
    assert got == status, body
    assert words in str(body["error"]) and "\n" not in str(body["error"]) and "Traceback" not in str(body["error"])
    assert call(server, "/api/runs")[0] == 200  # still serving


def test_writes_need_json_and_the_right_host(server: object) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)  # type: ignore[attr-defined]
    conn.request("POST", "/api/runs/box/apply", "metric=1", {"Content-Type": "application/x-www-form-urlencoded"})
    r = conn.getresponse()
    assert r.status == 400 and b"JSON" in r.read()
    conn.close()
    status, body = call(server, "/api/runs", headers={"Host": "evil.example:80"})
    assert status == 400 and "Host" in str(body["error"])


def test_empty_folder_says_how_to_make_a_run(tmp_path: Path) -> None:
    from pbss_viz.app_server import AppServer

    with AppServer([tmp_path]) as s:
        status, r = call(s, "/api/runs")
    assert status == 200 and r["runs"] == [] and "pbss run" in str(r["message"])


def test_cli_refuses_a_missing_folder(tmp_path: Path) -> None:
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "pbss_engine.cli", "app", str(tmp_path / "nope"), "--no-browser",
                        "--serve-for", "1"], capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode == 2 and "is not a folder" in p.stderr and "Traceback" not in p.stderr


def test_eval_per_grasp_numbers_join_the_trials(server: object, served: Path) -> None:
    from pbss_engine.io.grasps import read_grasps_xml

    doc = json.loads((served / "box" / "eval" / "per_grasp.json").read_text())
    (obj,) = doc["objects"].values()
    kept = {g.id for g in read_grasps_xml(served / "box" / "grasps.xml").grasps}
    assert set(obj["off_centring_mm"]) == kept and Path(obj["folder"]).resolve() == (served / "box").resolve()
    in_hand = obj["robustness"]["in_hand"]
    assert len(in_hand) == 4 and set(in_hand) <= kept
    assert all(len(v) == len(obj["robustness"]["perturbations"]) for v in in_hand.values())
    rows = call(server, "/api/runs/box/trials")[1]["trials"]
    by = {r["id"]: r for r in rows}  # type: ignore[union-attr,index]
    for gid, v in in_hand.items():
        assert by[gid]["robust"] is all(v)
    assert sum(r["robust"] is None for r in by.values()) == len(by) - 4
    assert all(r["off_centring_mm"] == pytest.approx(obj["off_centring_mm"][i], abs=1e-4) for i, r in by.items())
    survivors = sum(all(v) for v in in_hand.values())
    p = call(server, "/api/runs/box/relabel")[1]["precision"]
    assert p == {"evaluated_good": 4, "survivors": survivors, "value": survivors / 4}
    assert call(server, "/api/runs/box/relabel?pos_th=1e-7")[1]["precision"]["evaluated_good"] == 0  # type: ignore[index]
    assert call(server, "/api/runs/labelled/relabel")[1]["precision"] is None  # not evaluated


def test_files_are_served_in_byte_ranges(server: object) -> None:
    from pbss_viz.app_server import STATIC

    whole = (STATIC / "vendor" / "three.LICENSE").read_bytes()
    for rng, part, status in [("bytes=0-9", whole[:10], 206), ("bytes=10-", whole[10:], 206),
                              ("bytes=-5", whole[-5:], 206), (None, whole, 200)]:
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)  # type: ignore[attr-defined]
        conn.request("GET", "/static/vendor/three.LICENSE", headers={"Range": rng} if rng else {})
        r = conn.getresponse()
        assert (r.status, r.read()) == (status, part), rng
        conn.close()
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)  # type: ignore[attr-defined]
    conn.request("GET", "/static/vendor/three.LICENSE", headers={"Range": f"bytes={len(whole) + 5}-"})
    assert conn.getresponse().status == 416
    conn.close()


def make_validated_run(root: Path, cache_dir: Path) -> Path:
    """``<root>/validated``: test_validate.py's four ACRONYM grasps of a box with their own labels
    (three successes, one failure), validated on real MuJoCo trials: PBSS and the file disagree on
    two (a success that falls, a failure PBSS holds)."""
    import numpy as np
    import trimesh
    from test_interchange import write_acronym_h5
    from test_validate import BOX, CASES

    from pbss_engine.io.interchange import read_grasps
    from pbss_engine.orchestration.validate import validate_poses

    (root / "meshes").mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(BOX).export(root / "meshes" / "box.obj")
    write_acronym_h5(root / "box.h5", np.array([c[0] for c in CASES]), np.array([c[1] for c in CASES], float),
                     mesh="meshes/box.obj")
    g = read_grasps(root / "box.h5")
    out = root / "validated"
    validate_poses(g.raw_transforms, object_path=root / "meshes" / "box.obj", gripper="franka_hand",
                   frame="acronym", out=out, labels=g.labels, cache_dir=cache_dir,
                   source={"format": g.format, "file_frame": g.frame})
    return out


def test_a_validated_runs_agreement_with_its_file(tmp_path: Path, cache_dir: Path) -> None:
    from test_validate import CASES

    from pbss_viz.app_server import AppServer

    out = make_validated_run(tmp_path / "rec", cache_dir)
    saved = json.loads((out / "agreement.json").read_text())
    with AppServer([tmp_path / "rec"]) as s:
        _, r = call(s, "/api/runs")
        (run,) = r["runs"]  # type: ignore[misc]
        assert run["validated"] == {"format": "acronym", "frame": "acronym", "labels": True,
                                    "agreement": pytest.approx(0.5), "compared": 4}
        status, t = call(s, "/api/runs/validated/trials")
        assert status == 200
        rows = t["trials"]  # type: ignore[index]
        by = {x["id"]: x for x in rows}  # type: ignore[union-attr]
        assert [by[f"v{i:05d}"]["file_label"] for i in range(4)] == [bool(c[1]) for c in CASES]
        assert [by[f"v{i:05d}"]["agrees"] for i in range(4)] == [True, True, False, False]
        a = t["agreement"]  # type: ignore[index]
        # the page's numbers at the run's thresholds are agreement.json's
        assert a["confusion"] == saved["confusion"] and a["agreement"] == pytest.approx(saved["agreement"])  # type: ignore[index]
        assert a["agreement_held"] == pytest.approx(saved["agreement_held"])  # type: ignore[index]
        assert sorted(a["disagree_ids"]) == sorted(d["id"] for d in saved["disagreements"])  # type: ignore[index]
        assert {d["id"] for d in t["agreement_saved"]["disagreements"]} == {"v00002", "v00003"}  # type: ignore[index]
        assert "labels" not in t["agreement_saved"]  # type: ignore[operator]
        _, c = call(s, "/api/runs/validated/trials?format=columns")
        assert c["columns"]["candidates"]["file_label"] == [True, True, False, True]  # type: ignore[index]
        # thresholds no grasp meets: every held grasp turns bad, so only the file's failure agrees
        _, q = call(s, "/api/runs/validated/relabel?threshold=1&discovered_threshold=1&pos_th=1e-9")
        qa = q["agreement"]  # type: ignore[index]
        assert qa["confusion"]["good"] == {"file_success": 0, "file_failure": 0}  # type: ignore[index]
        assert qa["agreement"] == pytest.approx(0.25) and sorted(qa["disagree_ids"]) == ["v00000", "v00001", "v00003"]  # type: ignore[index]
    # an agreement.json written before it kept the labels: they follow from the saved outcomes and
    # the disagreements
    from pbss_viz.app_data import index_run

    (out / "agreement.json").write_text(json.dumps({k: v for k, v in saved.items() if k != "labels"}))
    assert index_run(out).file_labels.tolist() == [1, 1, 0, 1]  # type: ignore[union-attr]
