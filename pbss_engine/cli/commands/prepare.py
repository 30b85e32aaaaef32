"""``pbss prepare``: convex-decompose an object and build its scene (both cached)."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from pbss_engine.cli import args as cli_args


def add_command(sub: Any) -> None:
    p = sub.add_parser("prepare", help="convex-decompose an object and build its scene (cached)",
                       description="Load an object, decompose it with CoACD and build its MuJoCo scene with "
                                   "the gripper; both are cached for later runs.")
    cli_args.add_object_args(p)
    cli_args.add_cache(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (default: a short table)")
    cli_args.add_quiet(p)


def cmd_prepare(args: argparse.Namespace) -> int:
    from pbss_engine.gripper.registry import load_gripper
    from pbss_engine.orchestration.run_folder import prepare_object
    from pbss_engine.trials.scene import prepare_scene

    cfg = cli_args.run_config(args)
    gripper = load_gripper(cfg.gripper)
    t0 = time.perf_counter()
    obj = prepare_object(cfg, gripper)
    scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition, cache_dir=args.cache,
                          reporter=cli_args.reporter(args))
    seconds = time.perf_counter() - t0
    info = {
        "object": obj.path,
        "scale": obj.scale,
        "scale_reason": obj.scale_reason,
        "watertight": obj.watertight,
        "gripper": gripper.name,
        "hulls": scene.hulls,
        "mass_kg": scene.mass_kg,
        "scene_xml": scene.xml_path,
        "cached": scene.cached,
        "decomposition_seconds": scene.decomposition_seconds,
        "seconds": seconds,
    }
    if args.json:
        print(json.dumps(info))
    else:
        fit = f", scaled by {obj.fit_factor:.3g}" if obj.fit_factor != 1.0 else ""
        print(f"object   {obj.path} (scale {obj.scale:.6g}: {obj.scale_reason}{fit})")
        print(f"gripper  {gripper.name}")
        print(f"hulls    {scene.hulls}   mass {scene.mass_kg * 1000:.1f} g   watertight {obj.watertight}")
        print(f"scene    {scene.xml_path}  ({'from cache' if scene.cached else 'built'})")
        print(f"time     {seconds:.2f} s")
    return 0
