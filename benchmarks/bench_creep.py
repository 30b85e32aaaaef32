"""Creep of a pinched plate under a steady load below its friction limit, against MuJoCo's impratio.

A real pad pressed on a part holds a steady tangential load below μ·N still (static friction) and
slips above it. MuJoCo's soft contacts let a held object creep under any load, the softer the
friction constraint the faster; ``impratio`` makes friction harder than the normal direction
without changing μ. This measures it: ``franka_hand`` pinches a 60 × 60 × 4 mm plate (the pads'
full 17 mm, or ``--overlap``), gravity off; after the weld is released a steady force along the
pads (−Z, as gravity pulls) of a fraction of the Coulomb limit 2·μ·F, or a steady torque about the
closing axis of a fraction of the flat-pad limit 2·μ·F·r̄ (``bench_torsion.py``), is applied for
``--seconds``; the table gives the creep speed over the second half [mm/s or °/s].

    python benchmarks/bench_creep.py [--impratio 10 30 100] [--fractions 0.3 0.6 0.9 1.2] [--torsional 0.003 0.008]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from pbss_engine.gripper.registry import load_gripper
from pbss_engine.trials.contact_probe import creep, mean_radius, pinched_plate
from pbss_engine.trials.scene import PhysicsConfig


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--impratio", type=float, nargs="+", default=[10.0, 30.0, 100.0],
                    help="physics.impratio values to try (default 10 30 100)")
    ap.add_argument("--torsional", type=float, nargs="+", default=[0.003, 0.008],
                    help="physics.torsional_friction values for the torque rows [m] (default 0.003 0.008)")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.3, 0.6, 0.9, 1.2],
                    help="load as a fraction of the analytic limit (default 0.3 0.6 0.9 1.2)")
    ap.add_argument("--overlap", type=float, default=17.0, help="how far the plate reaches into the pads [mm] (default 17)")
    ap.add_argument("--seconds", type=float, default=0.6, help="how long the load is applied [s] (default 0.6)")
    args = ap.parse_args()
    gripper = load_gripper("franka_hand")
    force = gripper.force_n
    cache = Path(tempfile.mkdtemp(prefix="pbss_creep_"))
    base = PhysicsConfig()
    mu = base.object_friction
    overlap = args.overlap / 1000.0
    f_limit = 2 * mu * force
    t_limit = 2 * mu * force * mean_radius(2 * gripper.geometry.pad_half_width, overlap)
    print(f"franka_hand, {force:.0f} N per finger, μ {mu}, plate 60 x 60 x 4 mm, overlap {args.overlap:g} mm, gravity off; "
          f"limits: force 2·μ·F = {f_limit:.1f} N, torque 2·μ·F·r̄ = {t_limit:.3f} N·m; creep over the last "
          f"{args.seconds / 2:g} s")
    print(f"{'load':>6s} {'fraction':>8s} {'torsional':>9s} " + " ".join(f"{'impratio ' + format(ir, 'g'):>13s}" for ir in args.impratio))

    def speed(phys: PhysicsConfig, load: list[float], k: int) -> float:
        pinch = pinched_plate(phys, overlap=overlap, gripper=gripper, cache_dir=cache)
        return creep(pinch, np.array(load), seconds=args.seconds)[k]

    def cell(v: float, scale: float, unit: str) -> str:
        """v in m/s or rad/s; faster than 1 (it let go) prints "slips"."""
        return f"{'slips':>13s}" if v > 1.0 else f"{v * scale:8.2f} {unit:4s}"

    for frac in args.fractions:
        row = [speed(replace(base, impratio=ir), [0, 0, -frac * f_limit, 0, 0, 0], 0) for ir in args.impratio]
        print(f"{'force':>6s} {frac:8.2f} {'':>9s} " + " ".join(cell(v, 1000.0, "mm/s") for v in row))
    for mt in args.torsional:
        for frac in args.fractions:
            row = [speed(replace(base, impratio=ir, torsional_friction=mt), [0, 0, 0, 0, frac * t_limit, 0], 1)
                   for ir in args.impratio]
            print(f"{'torque':>6s} {frac:8.2f} {mt:9.4f} " + " ".join(cell(v, 180.0 / np.pi, "°/s") for v in row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
