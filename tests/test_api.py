"""The public surface: every name in __all__ resolves; the engine imports no viewer packages."""

from __future__ import annotations

import subprocess
import sys

import pbss_engine


def test_all_names_resolve() -> None:
    for name in pbss_engine.__all__:
        assert getattr(pbss_engine, name) is not None, name


def test_engine_imports_no_viz() -> None:
    code = (
        "import sys, pbss_engine, pbss_engine.pipeline, pbss_engine.cli, pbss_engine.evaluate\n"
        "bad = [m for m in ('pbss_viz', 'rerun', 'meshcat', 'foxglove', 'cv2', 'imageio') if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
