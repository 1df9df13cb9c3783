"""A one-hour simulated flight (360,000 steps) on the cores, in process (slow:
run with ``pytest -m slow tests/test_long_flight.py``; about 2 min).

Outputs stay finite, the aircraft still tracks the helix, both covariances are
symmetric positive definite at the end and the memory is flat: the resident
set grows by less than 8 MiB between 10 and 60 min of simulated time.
Numbers: ``python bench/bench_long_flight.py``.
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

_BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench_long_flight.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_long_flight", _BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def flight():
    return _bench().long_flight(60.0)


def test_one_hour_flight_completes_with_finite_outputs(flight):
    assert flight["completed"], flight["end_reason"]
    assert flight["steps"] == 360_000 and flight["simulated_s"] == pytest.approx(3600.0)
    assert flight["outputs_finite"]
    # still flying the helix (z_d = t): at 3600 m, on the reference
    assert flight["final_position_m"][2] == pytest.approx(3600.0, abs=1.0)
    assert flight["final_position_error_m"] < 0.5
    assert max(abs(e) for e in flight["final_attitude_error_deg"]) < 5.0
    assert flight["active_mode"] == 2 and flight["detection_time_s"] == pytest.approx(30.0, abs=1.0)


@pytest.mark.parametrize("which", ["P_cekf1", "P_cekf2"])
def test_covariances_symmetric_positive_definite_at_the_end(flight, which):
    p = flight[which]
    assert p["finite"] and p["cholesky_ok"]
    assert p["relative_asymmetry"] <= 1e-12
    assert p["min_eig"] > 0.0


def test_memory_flat(flight):
    rss = flight["rss_at_min_mib"]
    assert set(rss) == {"10", "30", "60"}
    assert flight["rss_growth_10min_to_end_mib"] < 8.0
    assert rss["30"] - rss["10"] < 8.0
    assert flight["peak_rss_mib"] < flight["rss_start_mib"] + 64.0
