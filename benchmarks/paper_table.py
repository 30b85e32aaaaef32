"""The paper's Table 1 and key figures, measured here, side by side with the published numbers.

EGAD objects (``../shared/data/egad_eval``) with ``franka_hand``, EGAD-style scaling, the default
config and every core: first CoACD for each object (cached in the user cache, reported apart), then
timed runs, then ``pbss eval`` on them: off-centring of every kept grasp and robustness of a seeded
sample of good grasps. EGAD objects have no hand-made references, so similarity is measured on
analytic shapes (box, cylinder, ring) run through the same pipeline against their analytic
reference sets, and labelled as such.

    python benchmarks/paper_table.py [--objects A0 B2 C4 D1 E3 G2 G4] [--ycb ...] [--gripper robotiq_2f85]
                                     [--robust-max 100] [--out DIR]

The robustness table also covers the shared YCB objects (``../shared/data/ycb``, metres, real size,
largest body) and counts good and confirmed discovered grasps apart.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pbss_engine.config import RunConfig, load_config
from pbss_engine.errors import PbssError
from pbss_engine.eval.evaluate import ObjectEval, evaluate_run, report_dict
from pbss_engine.eval.report import write_report
from pbss_engine.eval.similarity import parse_shape, shape_mesh
from pbss_engine.gripper.registry import load_gripper
from pbss_engine.io.run_record import read_run_record
from pbss_engine.orchestration.run_folder import prepare_object, versions
from pbss_engine.orchestration.stages import run_pipeline
from pbss_engine.trials.scene import prepare_scene

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "egad_eval"
OBJECTS = ("A0", "B2", "C4", "D1", "E3", "G2", "G4")
YCB = DATA.parent / "ycb"
SHAPES = ("box:0.05x0.04x0.06", "cylinder:0.025x0.07", "ring:0.02x0.03x0.03")

# as published (paper: 16 threads); the second method is the one the paper compares against
PAPER = {
    "time_per_grasp_s": (0.1487, 16, 2.6372, "MultiGripperGrasp"),
    "off_centring_mm": (4.402, None, 4.574, "compared method"),
    "similarity": (0.8088, None, 0.7385, "compared method"),
}
GOALS = {"time_per_grasp_s": "<= 0.02 on 2 cores", "off_centring_mm": "<= 2", "similarity": ">= 0.90 (analytic)",
         "robustness": ">= 95 %"}


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def fmt(v: float | None, spec: str) -> str:
    return "-" if v is None or not np.isfinite(v) else format(v, spec)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", nargs="*", default=list(OBJECTS), help="EGAD objects (fitted to the opening)")
    ap.add_argument("--ycb", nargs="*", default=None,
                    help="YCB objects at real size, by file stem (default, or --ycb alone: every one in ../shared/data/ycb)")
    ap.add_argument("--no-ycb", action="store_true", help="leave the YCB objects out")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", dest="overrides",
                    help="config keys on top of the default config, JSON values (e.g. decomposition.convex_ratio=0.98)")
    ap.add_argument("--shapes", nargs="*", default=list(SHAPES), help="analytic shapes for similarity")
    ap.add_argument("--gripper", default="franka_hand")
    ap.add_argument("--robust-max", type=int, default=100, help="good grasps re-simulated per object")
    ap.add_argument("--workers", type=int, default=0, help="0 = every core")
    ap.add_argument("--out", type=Path, default=None, help="keep runs and reports here (default: a temp folder)")
    args = ap.parse_args()

    if not DATA.is_dir():
        print(f"EGAD meshes not found at {DATA.resolve()}: this benchmark needs ../shared/data/egad_eval", file=sys.stderr)
        return 2
    missing = [o for o in args.objects if not (DATA / f"{o}.obj").is_file()]
    if missing:
        print(f"EGAD objects {missing} not in {DATA.resolve()}: choose among "
              f"{' '.join(sorted(p.stem for p in DATA.glob('*.obj')))}", file=sys.stderr)
        return 2
    work = args.out or Path(tempfile.mkdtemp(prefix="pbss_paper_table_"))
    work.mkdir(parents=True, exist_ok=True)
    cores = os.cpu_count() or 1
    workers = args.workers or cores
    t_all = time.perf_counter()
    load_start = os.getloadavg()
    gripper = load_gripper(args.gripper)

    shape_files = {}
    for spec in args.shapes:
        shape = parse_shape(spec)
        p = work / "shapes" / f"{shape.kind}.obj"
        p.parent.mkdir(parents=True, exist_ok=True)
        shape_mesh(shape).export(p)
        shape_files[spec] = p

    try:
        overrides = {k: json.loads(v) for k, v in (a.split("=", 1) for a in args.overrides)}
    except ValueError:
        print("--set takes KEY=VALUE pairs with JSON values, e.g. early_stop=true", file=sys.stderr)
        return 2

    def config(mesh: Path, fit: bool, bodies: str = "refuse") -> RunConfig:
        return load_config(None, {"object": str(mesh), "gripper": args.gripper, "fit_to_gripper": fit,
                                  "workers": workers, "bodies": bodies, **overrides})

    ycb = [] if args.no_ycb else args.ycb or sorted(p.stem for p in YCB.glob("*.obj"))
    jobs = [(o, config(DATA / f"{o}.obj", True)) for o in args.objects]
    jobs += [(y, config(YCB / f"{y}.obj", False, "largest")) for y in ycb]
    jobs += [(spec, config(p, False)) for spec, p in shape_files.items()]

    # 1. CoACD (cached per mesh in the user cache; reported apart, as the paper does)
    coacd: dict[str, tuple[float, bool]] = {}
    t0 = time.perf_counter()
    skipped: dict[str, str] = {}  # objects PBSS refuses (too large, unreadable, ...): reported, not fatal
    for name, cfg in jobs:
        try:
            obj = prepare_object(cfg, gripper)
            scene = prepare_scene(obj, gripper, physics=cfg.physics, decomposition=cfg.decomposition)
        except PbssError as e:
            skipped[name] = str(e)
            continue
        coacd[name] = (scene.decomposition_seconds, scene.decomposition_cached)
    t_coacd = time.perf_counter() - t0

    # 2. timed runs
    t0 = time.perf_counter()
    folders = {}
    cpu_s: dict[str, float] = {}  # process CPU time of each run, every thread: robust to a shared machine
    for name, cfg in jobs:
        if name in skipped:
            continue
        folder = work / "runs" / name.replace(":", "_")
        c0 = time.process_time()
        try:
            run_pipeline(cfg, out=folder, force=True)
        except PbssError as e:  # e.g. no candidate the gripper can take
            skipped[name] = str(e)
            continue
        cpu_s[name] = time.process_time() - c0
        folders[name] = folder
    t_runs = time.perf_counter() - t0

    # 3. evaluation
    t0 = time.perf_counter()
    egad: list[ObjectEval] = [evaluate_run(folders[o], robust_max=args.robust_max, workers=workers, name=o)
                              for o in [*args.objects, *ycb] if o in folders]
    shapes: list[ObjectEval] = [evaluate_run(folders[s], reference=s, robust=False, name=s)
                                for s in args.shapes if s in folders]
    write_report(work / "report_egad", egad)
    if shapes:
        write_report(work / "report_analytic", shapes)
    t_eval = time.perf_counter() - t0
    de = report_dict(egad)
    ds = report_dict(shapes)

    v = versions()
    print(f"PBSS paper table - {datetime.date.today().isoformat()}")
    print(f"machine: {cpu_name()}, {cores} cores ({workers} workers), {platform.platform()}")
    print(f"versions: pbss {v['pbss']}, mujoco {v['mujoco']}, coacd {v['coacd']}, python {v['python']}")
    print(f"gripper {gripper.name}; EGAD objects {' '.join(args.objects)} (fit to the opening); default config"
          + "".join(f", {k}={json.dumps(v)}" for k, v in overrides.items()))
    load_end = os.getloadavg()
    print(f"load average (1/5/15 min) at start {' '.join(f'{x:.2f}' for x in load_start)}, at end "
          f"{' '.join(f'{x:.2f}' for x in load_end)}: above {cores} the cores were shared and wall times inflate")
    for name, why in skipped.items():
        print(f"skipped {name}: {why}")
    print()
    print("Table 1 (measured here): time from sampling start to the end of validation per valid grasp")
    hdr = (f"{'object':22s} {'cand.':>6s} {'valid':>6s} {'sampling':>9s} {'scene':>7s} {'simul.':>8s} "
           f"{'s/grasp':>8s} {'core-s/gr':>9s} {'CPU-s/gr':>9s} {'CoACD s':>8s} {'good':>6s} {'disc.':>6s} {'conf.':>6s}")
    print(hdr)
    print("-" * len(hdr))
    for name, folder in folders.items():
        e = next(x for x in egad + shapes if x.name == name)
        t = e.timing
        rj = read_run_record(folder)
        cand = rj.candidates
        ca, cached = coacd[name]
        cf = rj.confirmation
        print(f"{name:22s} {cand:6d} {t.valid:6d} {t.stages['sampling']:9.2f} {t.stages['scene'] - t.stages['decomposition']:7.2f} "
              f"{t.stages['simulation']:8.2f} {fmt(t.per_valid_grasp, '8.4f')} {fmt(t.core_seconds_per_valid_grasp, '9.4f')} "
              f"{fmt(cpu_s[name] / t.valid if t.valid else None, '9.4f')} {ca:7.1f}{'*' if cached else ' '} "
              f"{rj.counts['good']:6d} {rj.counts['discovered']:6d} {cf.get('confirmed', 0):6d}")
    tp = de["time_per_grasp_s"]["overall"]
    egad_cpu = sum(cpu_s[e.name] for e in egad) / tp["valid_grasps"] if tp["valid_grasps"] else None
    print(f"{'EGAD + YCB overall':22s} {'':6s} {tp['valid_grasps']:6d} {'':9s} {'':7s} {'':8s} "
          f"{fmt(tp['per_valid_grasp'], '8.4f')} {fmt(tp['core_seconds_per_valid_grasp'], '9.4f')} {fmt(egad_cpu, '9.4f')}")
    print("s/grasp: wall seconds (sampling + scene - CoACD + simulation) / valid grasps (Table 1); core-s/gr: x workers;")
    print("CPU-s/gr: the process's CPU time over the whole run (every stage, every thread) / valid grasps;")
    print("* CoACD result from the cache: the seconds are those of its first run; valid = good + conf. (confirmed discovered)")
    print()

    oc = de["off_centring_mm"]
    rb = de["robustness"]
    sim = ds["similarity"]
    print("Key figures: ours (measured here) vs the paper (published)")
    hdr = f"{'figure':34s} {'ours':>10s} {'ours/core':>10s} {'paper':>9s} {'paper/thr':>10s} {'other':>9s}  {'other method':18s} goal"
    print(hdr)
    print("-" * len(hdr))
    pt, pthr, other, oname = PAPER["time_per_grasp_s"]
    print(f"{'time per valid grasp [s]':34s} {fmt(tp['per_valid_grasp'], '10.4f')} {fmt(tp['core_seconds_per_valid_grasp'], '10.4f')} "
          f"{pt:9.4f} {pt * pthr:10.4f} {other:9.4f}  {oname:18s} {GOALS['time_per_grasp_s']}")
    p, _, other, oname = PAPER["off_centring_mm"]
    print(f"{'off-centring, mean [mm]':34s} {fmt(oc['overall']['mean'], '10.3f')} {'':>10s} {p:9.3f} {'':>10s} {other:9.3f}  "
          f"{oname:18s} {GOALS['off_centring_mm']}")
    p, _, other, oname = PAPER["similarity"]
    print(f"{'similarity (analytic shapes)':34s} {fmt(sim['overall']['mean_of_objects'], '10.4f')} {'':>10s} {p:9.4f} {'':>10s} "
          f"{other:9.4f}  {oname:18s} {GOALS['similarity']}")
    frac = rb["overall"]["fraction"]
    print(f"{'good grasps surviving perturbations':34s} {fmt(None if frac is None else 100 * frac, '9.1f')}% {'':>10s} {'-':>9s} "
          f"{'':>10s} {'-':>9s}  {'':18s} {GOALS['robustness']}")
    frac_hand = rb["overall"].get("fraction_in_hand")
    print(f"{'  ... still in the hand (<5 mm/5 deg)':34s} {fmt(None if frac_hand is None else 100 * frac_hand, '9.1f')}%")
    print(f"{'CPU time per valid grasp [core-s]':34s} {fmt(egad_cpu, '10.4f')} {'':>10s} {'':>9s} {pt * pthr:10.4f}")
    print("paper: PBSS-GPD on 16 threads (per thread = x16); other: the method the paper compares against")
    print()
    print("Off-centring per object [mm] (all kept grasps)")
    print(f"{'object':10s} {'grasps':>7s} {'mean':>7s} {'median':>7s} {'q3':>7s} {'p90':>7s} {'max':>7s}")
    for name, o in oc["objects"].items():
        print(f"{name:10s} {o['n']:7d} {fmt(o['mean'], '7.3f')} {fmt(o['median'], '7.3f')} {fmt(o['q3'], '7.3f')} "
              f"{fmt(o['p90'], '7.3f')} {fmt(o['max'], '7.3f')}")
    print()
    names = rb["perturbations"]
    print(f"Robustness: fraction of good grasps (<= {args.robust_max} per object) still good or discovered; "
          "in hand: not fallen and within 5 mm / 5 deg of the release pose")
    print(f"{'object':24s} {'grasps':>7s} " + " ".join(f"{n:>17s}" for n in names) + f" {'all':>7s}"
          f" {'good':>6s} {'disc.':>6s} {'n disc':>6s}")
    for name, r in list(rb["objects"].items()) + [("overall", rb["overall"])]:
        print(f"{name:24s} {r['grasps']:7d} " + " ".join(fmt(r["per_perturbation"].get(n), "17.3f") for n in names)
              + f" {fmt(r['fraction'], '7.3f')} {fmt(r.get('fraction_good'), '6.3f')} "
              f"{fmt(r.get('fraction_discovered'), '6.3f')} {r.get('discovered_grasps', 0):6d}"
              f"   in hand {fmt(r.get('fraction_in_hand'), '5.3f')}")
    print()
    print("Similarity to analytic references (Eq. 6, per reference the best grasp of the run)")
    print(f"{'shape':28s} {'refs':>5s} {'grasps':>7s} {'mean':>7s} {'min':>7s}")
    for e in shapes:
        s = e.similarity
        assert s is not None
        print(f"{e.name:28s} {len(s.reference_ids):5d} {len(e.grasps):7d} {s.mean:7.4f} {fmt(float(s.best.min()) if s.best.size else None, '7.4f')}")
    print()
    print(f"wall time: CoACD {t_coacd:.1f} s, runs {t_runs:.1f} s, eval {t_eval:.1f} s, total {time.perf_counter() - t_all:.1f} s")
    print(f"reports: {work / 'report_egad' / 'report.md'}, {work / 'report_analytic' / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
