"""PBSS inspector: rerun and MCAP logs, offscreen video, browser replay, threshold sweeps and a live
interactive mode. Observes the engine through :class:`pbss_engine.orchestration.run_folder.RunObserver` and saved
run folders; the engine never imports this package.

Modules: ``palette`` (outcome colours), ``geometry`` (meshes, poses, wxyz↔xyzw), ``replay`` (a saved
run ready to replay), ``rerun_log``, ``mcap_log``, ``render`` (video), ``paper_media`` (clips and
stills for papers: presets, pages, framing), ``view`` (web viewer server), ``thresholds`` (sweeps),
``interactive`` (live mode), ``cli`` (commands).
"""

from __future__ import annotations

__all__ = ["geometry", "interactive", "mcap_log", "palette", "paper_media", "render", "replay", "rerun_log",
           "thresholds", "view"]
