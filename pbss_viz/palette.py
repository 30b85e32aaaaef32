"""Outcome colours, as in the paper's figures: green good, red failed (bad or fall), yellow discovered;
magenta for an unstable simulation, which selects and counts with the failed ones.

One table for every view (rerun, MCAP, video, the interactive page), so a trial has the same colour
everywhere. Colours are 8-bit sRGB.
"""

from __future__ import annotations

from typing import Literal

from pbss_engine.errors import InputError
from pbss_engine.metric import Outcome

RGB = tuple[int, int, int]

GOOD: RGB = (40, 200, 60)
FAILED: RGB = (225, 35, 35)
DISCOVERED: RGB = (250, 205, 0)
UNSTABLE: RGB = (200, 40, 200)  # the simulation went bad: no verdict on the grasp
NEUTRAL: RGB = (217, 140, 64)  # the object before its trial has an outcome

Group = Literal["good", "failed", "discovered"]
GROUPS: tuple[Group, ...] = ("good", "failed", "discovered")

_GROUP: dict[Outcome, Group] = {
    Outcome.GOOD: "good",
    Outcome.BAD: "failed",
    Outcome.FALL: "failed",
    Outcome.DISCOVERED: "discovered",
    Outcome.UNSTABLE: "failed",
}
_RGB: dict[Group, RGB] = {"good": GOOD, "failed": FAILED, "discovered": DISCOVERED}
_OWN_RGB: dict[Outcome, RGB] = {Outcome.UNSTABLE: UNSTABLE}  # outcomes coloured apart from their group


def outcome_group(outcome: Outcome) -> Group:
    """The figure colour group of an outcome: bad, fall and unstable are all "failed"."""
    return _GROUP[outcome]


def outcome_rgb(outcome: Outcome | None) -> RGB:
    """The colour of an outcome (``None``: not decided yet)."""
    if outcome is None:
        return NEUTRAL
    return _OWN_RGB.get(outcome) or _RGB[_GROUP[outcome]]


def outcome_hex(outcome: Outcome | None) -> str:
    r, g, b = outcome_rgb(outcome)
    return f"#{r:02x}{g:02x}{b:02x}"


def check_group(name: str) -> Group:
    if name not in GROUPS:
        raise InputError(f"unknown outcome group '{name}': choose one of {', '.join(GROUPS)}")
    return name  # type: ignore[return-value]
