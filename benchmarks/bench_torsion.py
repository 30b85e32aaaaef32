"""How much torque a pinched thin wall resists about the closing axis, against analytic limits.

A 60 × 60 mm plate (``--wall`` thick, 400 kg/m³) is pinched at its edge by ``franka_hand`` (the
pads overlap its top ``--overlap`` mm: a rim pinch; 17 mm = the whole pad), gravity off; after the
fingers closed and the weld released, a torque about the closing axis (Y) ramps from 0 to 2 N·m
over 2 s. The slip torque is where the plate has turned 1°. Analytic limits per grasp (two pads):

- MuJoCo's own (condim 4): Σ contacts μ_torsion · N = 2 · μ_t · F, the elliptic cone's torsion
  axis alone; more when several contacts per pad add sliding friction at lever arms;
- a flat pad on a flat wall (Coulomb, uniform pressure over the overlap patch w × h):
  2 · μ · F · r̄, r̄ the mean distance of the patch from its centre.

    python benchmarks/bench_torsion.py [--wall 4] [--overlap 4 8 17] [--torsional 0.003 0.006 0.008]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from pbss_engine.gripper.registry import load_gripper
from pbss_engine.trials.contact_probe import mean_radius, pinched_plate, slip_torque
from pbss_engine.trials.scene import PhysicsConfig


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wall", type=float, default=4.0, help="plate thickness [mm] (default 4)")
    ap.add_argument("--overlap", type=float, nargs="+", default=[4.0, 8.0, 17.0],
                    help="how far the plate reaches into the 17 mm pads [mm] (default 4 8 17)")
    ap.add_argument("--torsional", type=float, nargs="+", default=[0.003, 0.006, 0.008],
                    help="physics.torsional_friction values to try [m] (default 0.003 0.006 0.008)")
    args = ap.parse_args()
    gripper = load_gripper("franka_hand")
    force = gripper.force_n
    cache = Path(tempfile.mkdtemp(prefix="pbss_torsion_"))
    base = PhysicsConfig()
    mu = base.object_friction
    pad_w = 2 * gripper.geometry.pad_half_width
    print(f"franka_hand, {force:.0f} N per finger, μ {mu}, plate 60 x 60 x {args.wall:g} mm, gravity off")
    print(f"{'overlap mm':>10s} {'torsional':>9s} {'contacts':>8s} {'slip N·m':>9s} {'condim-4 2·μt·F':>16s} "
          f"{'flat pad 2·μ·F·r̄':>18s} {'slip/pad':>8s}")
    for overlap in args.overlap:
        r = mean_radius(pad_w, overlap / 1000.0)
        pad_limit = 2 * mu * force * r
        for mt in args.torsional:
            phys = replace(base, torsional_friction=mt)
            pinch = pinched_plate(phys, wall=args.wall / 1000.0, overlap=overlap / 1000.0, gripper=gripper, cache_dir=cache)
            tau, n = slip_torque(pinch), pinch.contacts
            print(f"{overlap:10.1f} {mt:9.4f} {n:8d} {tau:9.3f} {2 * mt * force:16.3f} {pad_limit:18.3f} "
                  f"{tau / pad_limit:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
