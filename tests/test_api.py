"""The public surface: every name in __all__ resolves; the engine imports no viewer packages."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import pbss_engine


def test_all_names_resolve() -> None:
    for name in pbss_engine.__all__:
        assert getattr(pbss_engine, name) is not None, name


def test_engine_imports_no_viz() -> None:
    code = (
        "import sys, pbss_engine, pbss_engine.orchestration.run_folder, pbss_engine.cli, pbss_engine.eval.evaluate\n"
        "bad = [m for m in ('pbss_viz', 'rerun', 'meshcat', 'foxglove', 'cv2', 'imageio') if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


# -- the documented Python API (pbss_engine.api, docs/api.md) --------------------------------------

README = Path(__file__).resolve().parents[1] / "README.md"
EXAMPLE_MARK = "<!-- the example below runs as written in tests/test_api.py -->"


def readme_example() -> str:
    """The README's Python example: the first ```python block after its marker."""
    text = README.read_text()
    assert EXAMPLE_MARK in text, "README.md lost the marked Python API example"
    block = re.search(r"```python\n(.*?)```", text[text.index(EXAMPLE_MARK):], re.S)
    assert block is not None
    return block.group(1)


def test_readme_example_runs_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capfd: pytest.CaptureFixture[str]) -> None:
    from pbss_engine import cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PBSS_CACHE", str(tmp_path / "cache"))
    trimesh.creation.box((40.0, 30.0, 50.0)).export(tmp_path / "part.stl")  # millimetres, as CAD writes
    assert cli.main(["batch", "part.stl", "--out", "datasets/mine", "--samples", "30", "--max-candidates", "8",
                     "--workers", "1", "--prepare-workers", "1", "--quiet"]) == 0
    capfd.readouterr()

    ns: dict[str, object] = {}
    exec(compile(readme_example(), "README.md", "exec"), ns)  # noqa: S102

    run, strict, same, data, table = (ns[k] for k in ("run", "strict", "same", "data", "table"))
    assert isinstance(run, pbss_engine.Run) and isinstance(strict, pbss_engine.Run)
    g = run.grasps
    n = len(g)
    assert 0 < n <= 64 and len(run.attempts) == sum(run.counts.values()) <= 64
    assert g.gripper_in_object.shape == (n, 4, 4) and g.object_in_gripper.shape == (n, 4, 4)
    assert np.allclose(g.gripper_in_object @ g.object_in_gripper, np.eye(4), atol=1e-9)
    pq = g.pos_quat()
    assert pq.shape == (n, 7) and np.allclose(np.linalg.norm(pq[:, 3:], axis=1), 1.0)
    assert np.allclose(pq[:, :3], g.gripper_in_object[:, :3, 3])
    assert set(g.outcome) <= {"good", "discovered"} and ((g.score >= 0) & (g.score <= 1)).all()
    assert "read as millimetres" in run.info["object"]["scale_reason"]

    # the arrays are grasps.xml's grasps, and the rescore is `pbss rescore`'s
    xml = pbss_engine.read_grasps_xml(tmp_path / "recordings" / "part" / "grasps.xml")
    assert [x.id for x in xml.grasps] == list(g.id)
    assert np.allclose([x.gripper_in_object.as_matrix() for x in xml.grasps], g.gripper_in_object, atol=1e-6)
    assert not (tmp_path / "recordings" / "part" / "rescored").exists()  # rescore writes only when asked
    capfd.readouterr()  # the example's own prints
    assert cli.main(["rescore", "recordings/part", "--pos-th", "0.0005", "--threshold", "0.95", "--json"]) == 0
    assert json.loads(capfd.readouterr().out)["counts"] == strict.counts
    assert strict.metric.pos_th == 0.0005 and strict.metric.rot_th == run.metric.rot_th
    assert same.counts == run.counts and (same.grasps.id == g.id).all()

    assert data.names == ("part",) and [len(r.grasps) for r in data] == [len(data["part"].grasps)]
    with open(tmp_path / "datasets" / "mine" / "grasps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(table["object"]) == len(rows) and set(table["object"]) == {"part"}
    assert np.allclose(table["pos_x"], [float(r["pos_x"]) for r in rows])
    assert list(table["object_in_gripper"]) == [int(r["object_in_gripper"]) for r in rows]


def test_grasps_select_rows_and_give_pos_quat() -> None:
    from pbss_engine.transforms import Pose

    poses = [Pose.from_arrays([0.01 * i, 0.0, 0.02], [np.cos(0.1 * i), 0.0, 0.0, np.sin(0.1 * i)]) for i in range(4)]
    g = pbss_engine.Grasps.from_rows([(f"o{i}", "good" if i % 2 else "discovered", "outer", 0.9 + 0.01 * i, 0.05, p)
                                      for i, p in enumerate(poses)])
    assert len(g) == 4 and len(g[1:3]) == 2 and len(g[g.outcome == "good"]) == 2
    one = g[3]
    assert len(one) == 1 and one.gripper_in_object.shape == (1, 4, 4) and list(one.id) == ["o3"]
    oig = g.pos_quat("object_in_gripper")
    assert np.allclose(oig, [p.as_array7() for p in poses])  # wxyz, as the poses were given
    gio = g.pos_quat()
    assert np.allclose(gio, [p.inverse().as_array7() for p in poses])
    assert pbss_engine.Grasps.from_rows([]).pos_quat().shape == (0, 7)
    with pytest.raises(pbss_engine.ConfigError, match="frame must be"):
        g.pos_quat("world")  # type: ignore[arg-type]


def test_api_refuses_what_is_not_a_run(tmp_path: Path) -> None:
    from pbss_engine.errors import ConfigError, InputError

    with pytest.raises(InputError, match="not a finished PBSS run"):
        pbss_engine.open_run(tmp_path)
    with pytest.raises(InputError, match="not a PBSS dataset"):
        pbss_engine.open_dataset(tmp_path)
    with pytest.raises(ConfigError, match="unknown config key 'sampels'"):
        pbss_engine.run(tmp_path / "x.stl", sampels=3)
