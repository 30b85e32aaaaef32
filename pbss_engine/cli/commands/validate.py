"""``pbss validate``: PBSS's trial and metric on grasps from another tool or dataset (the library:
:mod:`pbss_engine.orchestration.validate`, the file formats: :mod:`pbss_engine.io.interchange`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pbss_engine.cli import args as cli_args
from pbss_engine.errors import InputError

if TYPE_CHECKING:
    from pbss_engine.io.interchange import ExternalGrasps


def add_command(sub: Any) -> None:
    from pbss_engine.io.interchange import READ_FORMATS

    p = sub.add_parser("validate", help="run PBSS's trial and metric on grasps from another tool or dataset",
                       description="Validate grasps given in a file (ACRONYM .h5/.json, GraspGen JSON, "
                                   "MultiGripperGrasp JSON, PBSS grasps.xml/grasps.h5/candidates.json, or an "
                                   "(n, 4, 4) .npy) and write a normal run folder.")
    p.add_argument("grasps", type=Path, help="the grasps file")
    p.add_argument("--object", type=Path, default=None,
                   help="object mesh (OBJ or STL; default: the file's object path under --mesh-root)")
    p.add_argument("--mesh-root", type=Path, default=None,
                   help="folder the file's object path is relative to (default: the grasps file's folder, then its "
                        "parent, as ACRONYM's grasps/ and meshes/ sit side by side)")
    p.add_argument("--gripper", default=None,
                   help="PBSS gripper (see `pbss grippers`), MJCF path or menagerie:<robot> "
                        "(default: the one the file names, e.g. ACRONYM's panda = franka_hand)")
    p.add_argument("--frame", default=None,
                   help="frame of the file's poses: g_ref or one the gripper declares, e.g. acronym "
                        "(default: the gripper's frame for the format; g_ref for PBSS files; required for .npy)")
    p.add_argument("--format", dest="fmt", choices=READ_FORMATS, default=None,
                   help="file format (default: inferred from the suffix and keys)")
    p.add_argument("--scale", type=float, default=None,
                   help="mesh file units to metres (default: the file's object scale, else inferred, mm or m)")
    p.add_argument("--grasp-mode", choices=["outer", "inner"], default="outer",
                   help="outer: the hand starts open and closes on the object; inner: starts closed and opens "
                        "(default outer)")
    p.add_argument("--config", type=Path, default=None, help="JSON config (physics, trial, metric); flags override it (default: none, PBSS's defaults)")
    p.add_argument("--gravity", default=None, help="gravity set: down, five or six (default: down)")
    p.add_argument("--workers", type=int, default=None, help="threads; 0 = every core (default 0)")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default: recordings/<grasps file stem>-validate)")
    p.add_argument("--cache", type=Path, default=None, help="cache folder (default: $PBSS_CACHE or ~/.cache/pbss)")
    p.add_argument("--force", action="store_true", help="overwrite a finished or different run in --out (default off)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (default off)")
    p.add_argument("--json", action="store_true", help="print one JSON object (default off)")
    p.set_defaults(handler=cmd_validate)


def _object_path(args: argparse.Namespace, g: ExternalGrasps) -> Path:
    if args.object is not None:
        return Path(args.object)
    if not g.object_file or g.format == "mgg":
        raise InputError(f"'{args.grasps}' names no object mesh file: pass --object MESH")
    here = Path(args.grasps).absolute().parent
    # ACRONYM ships grasps/ beside meshes/: its object paths are relative to the grasps folder's parent
    roots = [Path(args.mesh_root)] if args.mesh_root is not None else [here, here.parent]
    for root in roots:
        if (root / g.object_file).is_file():
            return root / g.object_file
    raise InputError(f"the file's object '{g.object_file}' is not under {' or '.join(repr(str(r)) for r in roots)}: "
                     "pass --mesh-root DIR or --object MESH")


def _check_same_object(obj: Path, g: ExternalGrasps) -> None:
    """A mesh given with --object whose name differs from the one the file names is a mismatch."""
    if not g.object_file or g.format == "mgg":
        return
    named = Path(g.object_file.replace("\\", "/")).name
    if named and named != obj.name:
        raise InputError(f"the grasps are for '{named}' but --object is '{obj.name}': give the matching mesh "
                         "(or rename it if it is the same object)")


def cmd_validate(args: argparse.Namespace) -> int:
    from pbss_engine.io.interchange import read_grasps
    from pbss_engine.orchestration.validate import validate_file

    g = read_grasps(args.grasps, frame=args.frame, fmt=args.fmt, gripper=args.gripper)
    obj = _object_path(args, g)
    _check_same_object(obj, g)
    args.object = str(obj)
    args.gripper = args.gripper or g.gripper  # as given (an MJCF path stays a path), else the file's
    if args.scale is None and g.scale is not None:
        args.scale = g.scale
    args.out = args.out or Path("recordings") / f"{Path(args.grasps).stem}-validate"
    cfg = cli_args.run_config(args)
    res = validate_file(g, object_path=obj, out=args.out, cfg=cfg, gripper=cfg.gripper,
                        reporter=cli_args.reporter(args) if not args.json else None, force=args.force,
                        mode=args.grasp_mode, cache_dir=args.cache)
    c = res.summary.counts
    if args.json:
        print(json.dumps({"out": str(res.out), "counts": c, "grasps": len(res.results), "format": g.format,
                          "frame": g.frame, "agreement": None if res.agreement is None else
                          {k: res.agreement[k] for k in ("agreement", "agreement_held", "compared", "confusion")}}))
        return 0
    lines = [f"{len(res.results)} grasps ({g.format}, frame {g.frame}) validated: good {c['good']}, discovered "
             f"{c['discovered']}, bad {c['bad']}, fall {c['fall']}, unstable {c['unstable']}"]
    if res.agreement is not None:
        a = res.agreement
        lines.append(f"agreement with the file's labels: {a['agreement']:.1%} ({a['compared']} compared; "
                     f"{a['agreement_held']:.1%} counting discovered as held)")
        lines.append(f"{'PBSS outcome':14s} {'file success':>12s} {'file failure':>12s}")
        lines += [f"{o:14s} {row['file_success']:12d} {row['file_failure']:12d}" for o, row in a["confusion"].items()]
    lines.append(f"-> {res.out}")
    print("\n".join(lines))
    return 0
