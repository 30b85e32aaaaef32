"""Shared fixtures: real data under ../shared/data (skipped when absent) and tiny scenes."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data").resolve()
_MUJOCO_LOG_IN_ROOT = (ROOT / "MUJOCO_LOG.TXT").exists()


def pytest_configure(config: pytest.Config) -> None:
    """MuJoCo's log goes to a temporary folder for the session, in this process and in every
    ``pbss`` subprocess (through $PBSS_MUJOCO_LOG), never to MUJOCO_LOG.TXT in the working folder."""
    from pbss_engine.sim.mujoco_log import ENV, route_mujoco_log

    if not os.environ.get(ENV):
        os.environ[ENV] = str(Path(tempfile.mkdtemp(prefix="pbss-test-mujoco-log-")) / "MUJOCO_LOG.TXT")
    route_mujoco_log()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """A session that leaves MUJOCO_LOG.TXT in the repository root fails."""
    if not _MUJOCO_LOG_IN_ROOT and (ROOT / "MUJOCO_LOG.TXT").exists():
        print(f"\nerror: the test session left {ROOT / 'MUJOCO_LOG.TXT'} (MuJoCo's log belongs in $PBSS_MUJOCO_LOG)")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def data_path(*parts: str) -> Path:
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared data {p} is not available")
    return p


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One PBSS cache for the whole session (decompositions and scenes are reused)."""
    return tmp_path_factory.mktemp("pbss_cache")


# A minimal parallel-jaw hand in MJCF, for gripper-import tests: "<!--actuators-->" marks where
# a test puts (or leaves out) its actuator.
PARALLEL_JAW_MJCF = """<mujoco>
  <worldbody>
    <body name="palm">
      <geom type="box" size="0.02 0.05 0.01"/>
      <body name="left" pos="0 0.01 -0.04">
        <joint name="left" type="slide" axis="0 1 0" range="0 0.04"/>
        <geom type="box" size="0.01 0.004 0.025"/>
      </body>
      <body name="right" pos="0 -0.01 -0.04">
        <joint name="right" type="slide" axis="0 -1 0" range="0 0.04"/>
        <geom type="box" size="0.01 0.004 0.025"/>
      </body>
    </body>
  </worldbody>
  <tendon><fixed name="split"><joint joint="left" coef="0.5"/><joint joint="right" coef="0.5"/></fixed></tendon>
  <equality><joint joint1="left" joint2="right"/></equality>
  <!--actuators-->
</mujoco>
"""
