"""``pbss grippers``: the built-in grippers, as the registry finds them in ``grippers/``."""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_command(sub: Any) -> None:
    p = sub.add_parser("grippers", help="list the built-in grippers",
                       description="The registry's grippers (grippers/ and the folders of $PBSS_GRIPPERS) "
                                   "with their opening and grip force; any MJCF hand or menagerie:<robot> works too.")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table (default: table)")


def cmd_grippers(args: argparse.Namespace) -> int:
    from pbss_engine.gripper.registry import gripper_names, load_gripper

    rows = []
    for name in gripper_names():
        g = load_gripper(name)
        rows.append({"name": name, "opening_mm": round(g.geometry.max_opening * 1000, 1), "force_n": g.force_n,
                     "description": g.description})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"{'name':16s} {'opening':>9s} {'force':>7s}  description")
        for r in rows:
            print(f"{r['name']:16s} {r['opening_mm']:7.1f}mm {r['force_n']:5.0f} N  {r['description']}")
        print("also: an MJCF path, or menagerie:<robot> (mujoco-menagerie; offline: MENAGERIE_ROOT)")
    return 0
