"""``pbss export``: a finished run (or a batch dataset) in ACRONYM, GraspGen or MultiGripperGrasp
files (the library: :mod:`pbss_engine.io.interchange`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_command(sub: Any) -> None:
    from pbss_engine.io.interchange import EXPORT_FORMATS

    p = sub.add_parser("export", help="write a finished run as ACRONYM, GraspGen or MultiGripperGrasp files",
                       description="Write a run folder's validated grasps in another tool's format, in that "
                                   "tool's key names and gripper frame (docs/interchange.md).")
    p.add_argument("run_dir", type=Path,
                   help="run folder of `pbss run` or `pbss validate`, or a `pbss batch` dataset (every object)")
    p.add_argument("--format", dest="fmt", choices=EXPORT_FORMATS, required=True,
                   help="acronym (.h5 or .json), graspgen (.json) or mgg (.json)")
    p.add_argument("--out", type=Path, default=None,
                   help="file to write (default: RUN_DIR/export/<object>.<h5 for acronym, json otherwise>); for a "
                        "dataset, the folder of per-object files (default: DATASET/export/<format>)")
    p.add_argument("--mesh-root", type=Path, default=None,
                   help="folder the stored mesh path is relative to (default: the mesh's own folder)")
    p.add_argument("--frame", default=None,
                   help="gripper frame of the written transforms (default: the gripper's frame for the format)")
    p.add_argument("--discovered", action="store_true",
                   help="also write each discovered grasp's settled pose as a success row, after the attempts "
                        "(default off: one row per validated candidate)")
    p.set_defaults(handler=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    from pbss_engine.errors import InputError
    from pbss_engine.io.interchange import export_dataset, export_run
    from pbss_engine.io.run_record import read_run_record

    folder = Path(args.run_dir)
    kw = {"mesh_root": args.mesh_root, "frame": args.frame, "with_discovered": args.discovered}
    if not (folder / "run.json").is_file() and any(folder.glob("*/run.json")):  # a batch dataset
        paths = export_dataset(folder, args.fmt, args.out or folder / "export" / args.fmt, **kw)
        print(f"{args.fmt}: {len(paths)} objects -> {paths[0].parent}")
        return 0
    out = args.out
    if out is None:
        try:
            stem = Path(read_run_record(folder).object.path).stem
        except InputError:
            stem = "grasps"
        out = folder / "export" / f"{stem}.{'h5' if args.fmt == 'acronym' else 'json'}"
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    path = export_run(folder, args.fmt, out, **kw)
    print(f"{args.fmt} -> {path}")
    return 0
