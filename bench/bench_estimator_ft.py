"""One FTCEKF.step, before and after the every-sensor fault tolerance, side by side in one run.

    python bench/bench_estimator_ft.py [--baseline 3a96acd] [--steps 2000] [--repeat 7]

The baseline's src/estimator_fmu is written from git (``git show REV:path``) to a
temporary package ``estimator_fmu_base`` (its absolute imports renamed), so the
old and the new estimator run on the same recorded nominal flight (paper noise,
GPS 100 Hz, bench/run_all.record_flight) in the same process, interleaved.  Both
are also run on a flight with a GPS position failure at half time (the cost of
a rollback and of dead-reckoning).  Prints the median per-step time of each and
their ratio (the issue's budget: new / old <= 1.2 with every sensor monitored).
Also this revision with augmented states (issue 14): the 18-state filter (gyro and
magnetometer bias), every block of the first set on (25 states), and the recommended
23-state filter of campaigns 68-70 (gyro bias and scale factor, magnetometer bias, wind,
with the airframe and its motor lag in the process model), and the same with torque-gain
states in place of the scale-factor states (campaigns 77-79), 82's 25-state filter (torque
gains on every inverse-inertia term, gust states) and 85's 26 (the force gain too), against
its own 12-state filter.
"""
from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
TS = 0.01


def load_baseline(rev: str, where: Path):
    pkg = where / "estimator_fmu_base"
    pkg.mkdir()
    # every module the estimator had at that revision (monitor.py since the every-sensor layer)
    files = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", f"{rev}:src/estimator_fmu"],
                           capture_output=True, text=True, check=True).stdout.split()
    for f in (f for f in files if f.endswith(".py")):
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:src/estimator_fmu/{f}"],
                             capture_output=True, text=True, check=True).stdout
        (pkg / f).write_text(src.replace("estimator_fmu.", "estimator_fmu_base."))
    sys.path.insert(0, str(where))
    return importlib.import_module("estimator_fmu_base.ftcekf").FTCEKF


def with_gps_failure(rows, k0: int):
    """The rows with the GPS position reading 0 from row k0 on (a total failure)."""
    return [r if i < k0 else (r[0], r[1], [0.0, 0.0, 0.0], r[3], r[4], r[5]) for i, r in enumerate(rows)]


def per_step_us(cls, rows) -> float:
    est = cls() if isinstance(cls, type) else cls[0](**cls[1])
    t0 = time.process_time()          # CPU time: less disturbed by other processes on a shared machine
    for m, g, p, v, new, u in rows:
        est.step(m, g, p, v, new, u, TS)
    return (time.process_time() - t0) / len(rows) * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="3a96acd", help="git revision of the old estimator")
    ap.add_argument("--steps", type=int, default=2000, help="recorded flight steps")
    ap.add_argument("--repeat", type=int, default=7, help="interleaved repetitions")
    a = ap.parse_args(argv)
    from run_all import record_flight
    from estimator_fmu.ftcekf import FTCEKF as New
    from estimator_fmu.config import FilterTuning
    from plant_fmu.airframe import RECOMMENDED
    aug = {"new_18": (New, {"tuning": FilterTuning(gyro_bias_states=True, mag_bias_states=True)}),
           "new_25": (New, {"tuning": FilterTuning(gyro_bias_states=True, mag_bias_states=True,
                                                   disturbance_states=True, drag_state=True)}),
           "new_23af": (New, {"tuning": FilterTuning(gyro_bias_states=True, gyro_scale_states=True,
                                                     mag_bias_states=True, wind_states=True,
                                                     **{"process_" + k: v for k, v in RECOMMENDED.items()})}),
           "new_23tg": (New, {"tuning": FilterTuning(gyro_bias_states=True, torque_gain_states=True,
                                                     mag_bias_states=True, wind_states=True,
                                                     **{"process_" + k: v for k, v in RECOMMENDED.items()})}),
           "new_25tg": (New, {"tuning": FilterTuning(gyro_bias_states=True, torque_gain_states=True,
                                                     torque_gain_all_terms=True, gust_states=True,
                                                     mag_bias_states=True, wind_states=True,
                                                     **{"process_" + k: v for k, v in RECOMMENDED.items()})}),
           "new_26fg": (New, {"tuning": FilterTuning(gyro_bias_states=True, torque_gain_states=True,
                                                     torque_gain_all_terms=True, gust_states=True,
                                                     force_gain_states=True, mag_bias_states=True,
                                                     wind_states=True,
                                                     **{"process_" + k: v for k, v in RECOMMENDED.items()})})}
    rows = record_flight(a.steps)
    faulty = with_gps_failure(rows, a.steps // 2)
    with tempfile.TemporaryDirectory() as d:
        Old = load_baseline(a.baseline, Path(d))
        per_step_us(Old, rows[:200]), per_step_us(New, rows[:200])      # warm-up
        res = {k: [] for k in ("old", "new", "old_gps", "new_gps") + tuple(aug)}
        for _ in range(a.repeat):
            res["old"].append(per_step_us(Old, rows))
            res["new"].append(per_step_us(New, rows))
            for k, c in aug.items():
                res[k].append(per_step_us(c, rows))
            res["old_gps"].append(per_step_us(Old, faulty))
            res["new_gps"].append(per_step_us(New, faulty))
    med = {k: statistics.median(v) for k, v in res.items()}
    ratios = [n / o for n, o in zip(res["new"], res["old"])]
    best = {k: min(v) for k, v in res.items()}
    print(f"FTCEKF.step (process CPU time) on {len(rows)} recorded nominal steps; median of {a.repeat} "
          f"interleaved runs (fastest run: baseline {best['old']:.1f} us, this revision {best['new']:.1f} us, "
          f"ratio {best['new'] / best['old']:.3f})")
    print(f"  baseline {a.baseline:<12s}              : {med['old']:6.1f} us")
    print(f"  this revision                         : {med['new']:6.1f} us"
          f"   ratio {statistics.median(ratios):.3f} [{min(ratios):.3f}-{max(ratios):.3f}]")
    print(f"  GPS position zero at half time: baseline {med['old_gps']:6.1f} us, this revision "
          f"{med['new_gps']:6.1f} us (rollback + dead reckoning; baseline does not see it)")
    for k, label in (("new_18", "18 states (gyro + mag bias)"), ("new_25", "25 states (every block)"),
                     ("new_23af", "23 states + airframe model"),
                     ("new_23tg", "23 + airframe, torque gains"),
                     ("new_25tg", "25: all-term gains + gusts"),
                     ("new_26fg", "26: 25 + the force gain")):
        r = [x / n for x, n in zip(res[k], res["new"])]
        print(f"  this revision, {label:<27s}: {med[k]:6.1f} us   / 12 states {statistics.median(r):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
