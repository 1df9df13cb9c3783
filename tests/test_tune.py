"""GWO tuning of the SMC gains / FTCEKF Q (cosim.studies.tuning, cosim.cli.tune)."""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from controller_fmu.gains import TABLE2
from cosim.cli import main
from cosim.flight.coreloop import LoopConfig, LoopResult, Record, scenario_loop_config, simulate
from cosim.flight.scenarios import apply_tuned, load_scenario
from cosim.studies.tuning import (CONTROLLER_PARAMS, FILTER_PARAMS, CostConfig, HelixRanges, TuneSpec,
                                  default_bounds, flight_cost, make_problem, paper_values, run_tuning,
                                  tracking_errors, tuned_file_content, write_tuned)
from estimator_fmu.config import DetectorConfig

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------- the costs, bit for bit
# Costs computed with the tuning code's own closed loop, before it was removed: tune.simulate of
# cosim/studies/tune.py at commit e3265b5 (`git show e3265b5:cosim/studies/tune.py > old_tune.py`, then
# `old_tune.make_problem(old_tune.TuneSpec(**spec))[0](x).hex()`).  The same script compared old and new
# flights array by array, and the report's paper-scenario rows, all equal.  The points: the paper's
# values, a crash (3x the roll gains of Table 2) and points drawn uniformly in the search box (numpy
# default_rng(20261214)), written with float.hex.
T2 = "table 2"
OLD_LOOP_COSTS = [
    (dict(target="controller", horizon_s=20.0, seed=1), T2, "0x1.f9e92a20eda46p+8"),
    (dict(target="controller", horizon_s=20.0, seed=1), "crash", "0x1.e6950e0a934ebp+20"),
    (dict(target="controller", horizon_s=20.0, seed=1),
     "0x1.ebb637bace588p+6 0x1.71189dbd2384cp+6 0x1.8602beb4333e4p+4 0x1.3a08e835bc884p+6 0x1.7708845229fdep+3 "
     "0x1.22a0a9552465fp+3 0x1.368fd7a18ea50p+1 0x1.2255e6a646650p+2 0x1.dac505fa6d562p-1 0x1.46ec9972bca29p+2 "
     "0x1.6c89eb40e3ccap-1 0x1.2aa42fb4659cbp+3", "0x1.e3c5326479944p+8"),
    (dict(target="controller", horizon_s=5.0, seed=3, cost=CostConfig(form="paper")),
     "0x1.fb8a3f63d9d4bp+6 0x1.f28fedbf9844dp+5 0x1.48ad0c6ec7c32p+5 0x1.e1f34dbbc02acp+6 0x1.d1e6c0463b96cp+2 "
     "0x1.e3bf844e1978ap+2 0x1.35da664768b1ep+1 0x1.e08b79b881b21p+2 0x1.54940da4e5214p+1 0x1.1e239f541a5dap+1 "
     "0x1.141a171bbafb0p-1 0x1.19f738bd9ef25p+4", "0x1.3d15084871f2fp+9"),
    (dict(target="controller", horizon_s=6.0, seed=2, feedback="estimate"),
     "0x1.1bb9997285740p+7 0x1.f501ad746cf29p+5 0x1.1b9ac287f0277p+5 0x1.371e8ef8e0c40p+7 0x1.e2e0493312552p+2 "
     "0x1.0cbceee6dda73p+3 0x1.ba26dfc345b1cp+0 0x1.4a5ed0baa1264p+2 0x1.340aacc738020p+1 0x1.565d7b72626e2p+2 "
     "0x1.2823095e5febap+0 0x1.0a4f0e52bef97p+3", "0x1.2f9f5ce8206c5p+9"),
    (dict(target="filter", horizon_s=20.0, seed=1), "table 5 optimized", "0x1.2f5c2696e57dcp-2"),
    (dict(target="filter", horizon_s=20.0, seed=1),
     "-0x1.7d5195b62f7b4p+2 -0x1.cb7f99f0d02e2p+2 -0x1.6bb202b43c3d2p+3 -0x1.ddcdd22b8d7d3p+2",
     "0x1.df872b3ed7138p-4"),
    (dict(target="filter", horizon_s=8.0, seed=4, fault_time_s=6.0,
          cost=CostConfig(form="paper", filter_error="rates")),
     "-0x1.bd8efb0e6f8ecp+1 -0x1.70bbba5a6678ap+3 -0x1.43b8f12a6d64bp+3 -0x1.388a1b594c164p+3",
     "0x1.5a4471f10a284p-2"),
]


@pytest.mark.parametrize("spec, point, cost_hex", OLD_LOOP_COSTS)
def test_costs_equal_the_removed_tuning_loop(spec, point, cost_hex):
    """The core loop's Record.TRACKING / ESTIMATION flights give the old loop's costs: bit for bit on
    the machine that recorded them, to 1e-9 relative on others (numpy's OpenBLAS picks its kernel
    for the CPU, and an AMD EPYC's rounds the filter's matrix products differently in the last bit:
    607.245022788841 against 607.2450227888409)."""
    cost, _, _ = make_problem(TuneSpec(**spec))
    if point == T2 or point == "crash":
        x = cost.point(paper_values("controller")["Table 2"])
        if point == "crash":
            x[:2] *= 3.0                                  # lambda_phi, k_phi: the flight ends early
    elif point == "table 5 optimized":
        x = cost.point(paper_values("filter")["Table 5 optimized"])
    else:
        x = np.array([float.fromhex(v) for v in point.split()])
    c = cost(x)
    assert c == pytest.approx(float.fromhex(cost_hex), rel=1e-9, abs=0.0), (c, float.fromhex(cost_hex))
    assert cost.fly(x).completed == (point != "crash")


def test_shipped_tuned_filter_costs_reproduce():
    """examples/tuned_filter.toml (commit 826c96f) was made with the detector at pfa 1e-6, stuck_count 10
    and the plant at 4 RK4 sub-steps (the defaults of that commit; docs/tuning.md).  With those settings
    its three recorded costs (GWO's best and the two Table 5 Q) come out bit for bit on the machine that
    recorded them, to 1e-9 relative elsewhere (the BLAS kernel, as above)."""
    raw = tomllib.loads((ROOT / "examples" / "tuned_filter.toml").read_text())
    m = raw["meta"]
    spec = TuneSpec("filter", wolves=m["wolves"], iterations=m["iterations_max"], seed=m["seed"],
                    horizon_s=m["horizon_s"], fault_time_s=m["fault_time_s"])
    cost, _, seeds = make_problem(spec)
    assert seeds["sensor_seed"] == m["sensor_seed"]
    then = replace(cost.loop, n_substeps=4, detector=DetectorConfig(pfa_upper=1e-6, pfa_lower=1e-6, stuck_count=10))
    cost = replace(cost, loop=then)
    same = (lambda v: pytest.approx(v, rel=1e-9, abs=0.0))
    assert cost(cost.point(raw["parameters"]["FTCEKF"])) == same(m["cost"])
    pv = paper_values("filter")
    assert cost(cost.point(pv["Table 5 optimized"])) == same(m["cost_table_5_optimized"])
    assert cost(cost.point(pv["Table 5 not optimized"])) == same(m["cost_table_5_not_optimized"])


def test_each_target_flies_what_its_cost_reads():
    """Controller (truth feedback): no sensors or filter are flown; filter: the estimate is kept, also
    on truth feedback (the removed loop raised there), and its cost is the cost of the full trace."""
    c, b, _ = make_problem(TuneSpec("controller", horizon_s=2.0))
    fl = c.fly(b.mean(axis=1))
    assert fl.x_hat is None and fl.detection_time_s is None and fl.att_d.shape == (201, 3)
    spec = TuneSpec("filter", horizon_s=2.0, feedback="truth", seed=5)
    c, b, _ = make_problem(spec)
    x = b.mean(axis=1)
    fl = c.fly(x)
    full = simulate(c.loop_config(x), Record.TRACE)
    assert np.array_equal(fl.x_hat, full.x_hat) and np.array_equal(fl.x_true, full.x_true)
    e = full.x_hat[full.t > 1.0 + 1e-9, 0:3] - full.x_true[full.t > 1.0 + 1e-9, 0:3]
    e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert c(x) == pytest.approx(float(np.sum(e * e)), rel=1e-12) and c(x) > 0.0


def test_flight_ends_early_on_unstable_gains_and_is_penalised():
    bad = replace(TABLE2, lambda_phi=3 * TABLE2.lambda_phi, k_phi=3 * TABLE2.k_phi)
    fl = simulate(LoopConfig(stop_time_s=2.0, gains=bad, feedback="truth"), Record.TRACKING)
    end = float(fl.t[-1])
    assert not fl.completed and end < 2.0 and "Quadrotor" in fl.end_reason
    c0 = flight_cost(fl, "controller", 2.0, CostConfig(crash_penalty_per_s=0.0))
    c1 = flight_cost(fl, "controller", 2.0, CostConfig(crash_penalty_per_s=1e5))
    assert c1 - c0 == pytest.approx(1e5 * (2.0 - end), rel=1e-12)


def _synthetic_flight(n=11, dt=0.1):
    t = np.arange(n) * dt
    x = np.zeros((n, 12))
    return LoopResult(t, x, x.copy(), None, np.zeros((n, 3)), None, None, None, True, "completed", None,
                      att_d=np.zeros((n, 3)))


def test_controller_cost_forms_and_yaw_wrap():
    fl = _synthetic_flight()
    fl.att_d[:, 0] = 0.1                      # e_phi = +0.1 rad
    fl.ref_pos[:, 0] = -0.1                   # e_x = -0.1 m: cancels e_phi in the paper's sum
    fl.att_d[:, 2] = np.pi - 0.05             # psi_d = pi - 0.05, psi = -pi + 0.05: e_psi = -0.1 (wrapped)
    fl.x_true[:, 2] = -np.pi + 0.05
    e = tracking_errors(fl)
    assert e.shape == (10, 6)                 # samples 1..n
    assert np.allclose(e[:, 2], -0.1)
    assert flight_cost(fl, "controller", 1.0, CostConfig("squares")) == pytest.approx(10 * 3 * 0.01)
    assert flight_cost(fl, "controller", 1.0, CostConfig("paper")) == pytest.approx(10 * 0.01)
    assert flight_cost(fl, "controller", 1.5, CostConfig("paper", crash_penalty_per_s=2.0)) == \
        pytest.approx(10 * 0.01 + 2.0 * 0.5)


def test_filter_cost_counts_only_post_failure_samples():
    fl = _synthetic_flight()
    fl.x_hat[:, 0] = 0.2                      # roll error 0.2 rad everywhere
    fl.x_hat[:, 4] = 1.0                      # theta_dot error 1 rad/s everywhere
    att = CostConfig(filter_error="attitude")
    assert flight_cost(fl, "filter", 1.0, att, after_s=0.5) == pytest.approx(5 * 0.04)   # t = 0.6 .. 1.0
    assert flight_cost(fl, "filter", 1.0, att) == pytest.approx(10 * 0.04)
    assert flight_cost(fl, "filter", 1.0, CostConfig(filter_error="rates"), after_s=0.5) == pytest.approx(5.0)


def test_table2_cheaper_than_bad_gains():
    cost, bounds, _ = make_problem(TuneSpec("controller", horizon_s=5.0, seed=3))
    x2 = cost.point({n: getattr(TABLE2, n) for n in CONTROLLER_PARAMS})
    assert np.allclose(x2, np.mean(bounds, axis=1) / 1.25, rtol=1e-14)    # Table 2 inside the [0.5, 2] x box
    assert cost(x2) < cost(x2 / 10.0) / 5.0


def test_random_helix_is_seeded_and_in_range():
    a = make_problem(TuneSpec("controller", seed=11))[0].reference
    b = make_problem(TuneSpec("controller", seed=11))[0].reference
    c = make_problem(TuneSpec("controller", seed=12))[0].reference
    assert a == b and a != c
    r = HelixRanges()
    assert r.radius_m[0] <= a.radius_m <= r.radius_m[1]
    assert r.omega_rad_s[0] <= a.omega_rad_s <= r.omega_rad_s[1]
    assert r.climb_m_s[0] <= a.climb_m_s <= r.climb_m_s[1]


# ---------------------------------------------------------------------------- tuning runs
def _run_cli(tmp_path, *args):
    res = CliRunner().invoke(main, ["tune", *args], catch_exceptions=False)
    return res


def test_cli_tiny_controller_run(tmp_path):
    out = tmp_path / "tuned.toml"
    args = ["controller", "--wolves", "4", "--iterations", "2", "--horizon", "2", "--seed", "3",
            "--check-time", "0", "--quiet", "--out", str(out)]
    res = _run_cli(tmp_path, *args)
    assert res.exit_code == 0, res.output
    raw = tomllib.loads(out.read_text())
    smc = raw["parameters"]["SMC"]
    assert set(smc) == set(CONTROLLER_PARAMS)
    lo, hi = default_bounds("controller").T
    v = np.array([smc[n] for n in CONTROLLER_PARAMS])
    assert np.all(v >= lo) and np.all(v <= hi)
    m = raw["meta"]
    assert (m["seed"], m["wolves"], m["iterations"], m["horizon_s"], m["evaluations"]) == (3, 4, 2, 2.0, 12)
    assert 0.0 < m["cost"] < 1e5 and 0.0 < m["cost_table_2"] < 1e5 and m["feedback"] == "truth"
    # accepted by apply_tuned: the SMC FMU gets exactly these values
    scn = apply_tuned(load_scenario("paper-s2"), out)
    assert {k: scn.fmu_parameters()["SMC"][k] for k in CONTROLLER_PARAMS} == smc
    rep = tmp_path / "tuned_report"
    assert (rep / "report.md").exists() and (rep / "convergence.png").stat().st_size > 1000
    text = (rep / "report.md").read_text()
    assert "GWO" in text and "DE" in text and "Table 2" in text
    # same seed -> same file (apart from wall times and platform)
    out2 = tmp_path / "again.toml"
    assert _run_cli(tmp_path, *args[:-1], str(out2), "--no-report").exit_code == 0
    raw2 = tomllib.loads(out2.read_text())
    assert raw2["parameters"] == raw["parameters"]
    assert raw2["meta"]["cost"] == m["cost"] and raw2["meta"]["cost_de"] == m["cost_de"]
    assert not (tmp_path / "again_report").exists()
    # another seed -> other values
    out3 = tmp_path / "other.toml"
    assert _run_cli(tmp_path, *args[:-3], "--seed", "4", "--quiet", "--no-report", "--out",
                    str(out3)).exit_code == 0
    assert tomllib.loads(out3.read_text())["parameters"] != raw["parameters"]


def test_filter_run_workers_independent_and_accepted(tmp_path):
    spec = TuneSpec("filter", wolves=4, iterations=2, horizon_s=2.0, seed=2, compare_de=False)
    a = run_tuning(spec, progress=False)
    b = run_tuning(replace(spec, workers=2), progress=False)
    assert np.array_equal(a.gwo.trace_f, b.gwo.trace_f) and a.params == b.params
    assert a.de is None and a.gwo.n_evaluations == 12
    assert set(a.paper_costs) == {"Table 5 optimized", "Table 5 not optimized"}
    path = write_tuned(tmp_path / "q.toml", a)
    raw = tomllib.loads(path.read_text())
    ftc = raw["parameters"]["FTCEKF"]
    assert ftc["q_preset"] == "custom" and all(1e-12 <= ftc[n] <= 1e-2 for n in FILTER_PARAMS)
    assert raw == tomllib.loads(path.read_text()) and raw["meta"]["fault_time_s"] == 1.0
    scn = apply_tuned(load_scenario("paper-s2-opt"), path)
    p = scn.fmu_parameters()["FTCEKF"]
    assert p["q_preset"] == "custom" and all(p[n] == ftc[n] for n in FILTER_PARAMS)
    # the core loop reads the file the way the FMU does
    tuning = scenario_loop_config(scn).tuning
    assert (tuning.Q1, tuning.Q2, tuning.Q3, tuning.Q4) == tuple(ftc[n] for n in FILTER_PARAMS)
    assert tuned_file_content(a)["meta"]["cost"] == a.gwo.f_best


@pytest.mark.parametrize("kw, match", [
    (dict(wolves=-1), "wolves"), (dict(wolves=2), "wolves"), (dict(iterations=0), "iterations"),
    (dict(seed=-1), "seed"), (dict(workers=0), "workers"), (dict(horizon_s=-2.0), "horizon_s"),
    (dict(target="plant"), "target"), (dict(fault_time_s=25.0), "fault_time_s"),
    (dict(feedback="radar"), "feedback"),
])
def test_bad_spec(kw, match):
    kw = {"target": "filter", **kw}
    with pytest.raises(ValueError, match=match):
        TuneSpec(**kw)


def test_cli_bad_argument_exit_code(tmp_path):
    res = CliRunner().invoke(main, ["tune", "controller", "--wolves", "-1", "--out", str(tmp_path / "x.toml")])
    assert res.exit_code == 2
    assert "wolves must be an integer >= 3" in res.output
    assert not (tmp_path / "x.toml").exists()
