"""Shared fixtures: real data under ../shared/data (skipped when absent) and tiny scenes."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

DATA = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data").resolve()


def data_path(*parts: str) -> Path:
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared data {p} is not available")
    return p


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One PBSS cache for the whole session (decompositions and scenes are reused)."""
    return tmp_path_factory.mktemp("pbss_cache")
