"""Per-step cost of the sensor and controller cores (formerly two timed tests).

Usage:  python bench/bench_cores.py [--steps 20000] [--repeat 5]

Speed is shown here, never asserted in tests/ (issue 32, item 18): a wall-time bound
in a test makes CI depend on the machine (tests/test_sensors_core.py's
``test_speed_20000_steps`` failed at 71.7 us per step on another 2-core machine).

Prints, median (min-max) of ``--repeat`` interleaved repetitions, the time per step [us] of

1. ``SensorSuite.measure`` (mems profile, a mag bias fault armed) on a smooth helix state;
2. ``SMCController.step_tuple`` on the plant's initial state.

The former test bounds were 50 us per sensor step (1.0 s for 20000 steps) and 200 us per
controller step; they are printed next to the figures for reference.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

DT_S = 0.01


def _helix_state(k: int) -> np.ndarray:
    t = k * DT_S
    return np.array([0.1 * math.sin(t), 0.08 * math.cos(0.7 * t), 0.3 * t,
                     0.1 * math.cos(t), -0.056 * math.sin(0.7 * t), 0.3,
                     math.cos(0.5 * t), math.sin(0.5 * t), t,
                     -0.5 * math.sin(0.5 * t), 0.5 * math.cos(0.5 * t), 1.0])


def sensors_us_per_step(steps: int) -> float:
    from sensors_fmu.core import SensorSuite
    from sensors_fmu.faults import FaultSpec
    s = SensorSuite("mems", seed=1, faults=[FaultSpec(), FaultSpec("mag", "bias", magnitude=1.0)])
    xs = [_helix_state(k) for k in range(2000)]
    t0 = time.perf_counter()
    for k in range(steps):
        s.measure(xs[k % 2000], k)
    return (time.perf_counter() - t0) / steps * 1e6


def controller_us_per_step(steps: int) -> float:
    from controller_fmu.smc import SMCController
    from plant_fmu.plant import PlantCore
    c = SMCController()
    x = list(PlantCore().state)
    t0 = time.perf_counter()
    for i in range(steps):
        c.step_tuple(x, i * DT_S)
    return (time.perf_counter() - t0) / steps * 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    figs: dict[str, list[float]] = {"sensors": [], "controller": []}
    for _ in range(a.repeat):                      # interleaved: both see the same load
        figs["sensors"].append(sensors_us_per_step(a.steps))
        figs["controller"].append(controller_us_per_step(max(a.steps // 10, 1)))
    bounds = {"sensors": 50.0, "controller": 200.0}
    for name, v in figs.items():
        print(f"{name:10s} {statistics.median(v):8.1f} us per step ({min(v):.1f}-{max(v):.1f}), "
              f"former test bound {bounds[name]:g} us")


if __name__ == "__main__":
    main()
