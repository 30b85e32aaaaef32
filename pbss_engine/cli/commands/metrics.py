"""``pbss metrics``: the extra per-trial metrics a run may enable (``--extra-metric NAME``)."""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_command(sub: Any) -> None:
    p = sub.add_parser("metrics", help="list the extra per-trial metrics (--extra-metric NAME)",
                       description="The metrics `pbss run --extra-metric NAME` can add to every trial, with their "
                                   "fields and units: built-ins and the pbss.metrics entry points of installed "
                                   "packages (docs/metrics.md).")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of text (default: text)")
    p.set_defaults(handler=cmd_metrics)


def cmd_metrics(args: argparse.Namespace) -> int:
    from pbss_engine.metric.registry import registered_metrics

    rows: list[dict[str, Any]] = [{"name": m.name, "description": m.description,
             "fields": [{"name": f.name, **f.to_json()} for f in m.fields]}
            for _, m in sorted(registered_metrics().items())]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for r in rows:
        print(f"{r['name']}: {r['description']}")
        for f in r["fields"]:
            unit = f" [{f['unit']}]" if f["unit"] else ""
            print(f"  {f['name']}{unit}: {f['description']}")
    print("enable with --extra-metric NAME (or metric.extra in --config); write one: docs/metrics.md")
    return 0
