"""``pbss eval``: the paper's evaluation metrics (being written: see issue 6)."""

from __future__ import annotations

import argparse


def add_command(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("eval", help="similarity, centring, robustness and time per grasp of a run")
    p.add_argument("run_dir")
    p.set_defaults(handler=lambda args: 1)
