"""Monte Carlo campaigns (cosim.studies.campaign): spec, expansion, execution (local, Dask LocalCluster),
streaming + resume, metrics, statistics, report, FMU cross-check.  Flights are 8 s long."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.studies.campaign import stats as S
from cosim.studies.campaign.metrics import NIS_PFA_GRID, _completions, flight_metrics
from cosim.studies.campaign.params import make_params
from cosim.studies.campaign.runner import CampaignInterrupted, execute, run_task, task_of, verify_fmu
from cosim.studies.campaign.spec import SpecError, load_spec, parse_spec
from cosim.studies.campaign.store import CampaignError, load_columns
from cosim.flight.coreloop import simulate

ROOT = Path(__file__).resolve().parents[1]

TINY = {
    "campaign": {"name": "tiny", "runs": 2, "seed": 5},
    "fixed": {"duration_s": 8.0, "fault_sensor": "gyro"},
    "grid": {"fault_mode": ["none", "zero"]},
    "random": {"fault_time_s": {"uniform": [6.0, 7.0]}, "helix_radius_m": {"uniform": [1.5, 2.5]}},
}

VOLATILE = ("wall_time_s", "worker")
#: The ``ftcekf`` entry point (``python -m cosim.cli`` would not register the sub-command modules).
FTCEKF = [sys.executable, "-c", "from cosim.cli import main; main()"]


def _metrics(out: Path) -> dict:
    recs = {}
    for f in sorted((out / "runs").glob("*.json")):
        r = json.loads(f.read_text())
        recs[r["run_id"]] = ({k: v for k, v in r["metrics"].items() if k not in VOLATILE}, r["params"])
    return recs


def _toml(d: dict) -> str:
    lines = []
    for sec, body in d.items():
        if sec == "case":
            for c in body:
                lines.append("[[case]]")
                lines += [f"{k} = {json.dumps(v)}" for k, v in c.items()]
            continue
        lines.append(f"[{sec}]")
        for k, v in body.items():
            if isinstance(v, dict):
                (kind, args), = v.items()
                lines.append(f"{k} = {{{kind} = {json.dumps(args)}}}")
            else:
                lines.append(f"{k} = {json.dumps(v)}")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------- spec
@pytest.mark.parametrize("raw, words", [
    ({"fixed": {"mass_facter": 1.0}}, ["fixed", "mass_facter", "unknown key"]),
    ({"fixed": {"duration_s": "long"}}, ["duration_s", "expected a finite number"]),
    ({"fixed": {"noise": "loud"}}, ["noise", "'loud'", "paper"]),
    ({"grid": {"trajectory": "helix"}}, ["grid.trajectory", "list"]),
    ({"grid": {"fault_mode": ["zero", "wobble"]}}, ["grid.fault_mode", "fault_mode", "wobble"]),
    ({"random": {"mass_factor": {"gauss": [1, 2]}}}, ["random.mass_factor", "gauss", "uniform"]),
    ({"random": {"mass_factor": {"uniform": [1.2, 0.9]}}}, ["random.mass_factor", "low > high"]),
    ({"random": {"noise": {"uniform": [0, 1]}}}, ["random.noise", "choice"]),
    ({"random": {"stuck_count": {"integers": [1, 5]}}}, ["stuck_count", ">= 0"]),
    ({"fixed": {"seed": 3}, "random": {"seed": {"integers": [0, 9]}}}, ["seed", "[fixed]", "[random]"]),
    ({"grids": {}}, ["[grids]", "unknown section"]),
    ({"campaign": {"runz": 3}}, ["campaign.runz"]),
    ({"campaign": {"runs": 0}}, ["campaign.runs"]),
    ({"fixed": {"fault_time_s": 50.0, "duration_s": 40.0}}, ["fault_time_s", "duration_s"]),
    ({"fixed": {"stuck_count": 1}}, ["stuck_count", "0 disables"]),
    ({"fixed": {"fault_axes": "xq"}}, ["fault_axes"]),
    ({"fixed": {"mu": 3.0}, "case": [{"label": "a", "mu": 2.0}]}, ["mu", "[fixed]", "case[0]"]),
    ({"case": [{"label": "a"}, {"label": "a"}]}, ["label", "twice"]),
    ({"case": [{"label": "a", "pfa_upper": 0.7}]}, ["case[0]", "pfa_upper"]),
])
def test_spec_errors_name_the_key(raw, words):
    with pytest.raises(SpecError) as exc:
        parse_spec(raw)
    msg = str(exc.value)
    for w in words:
        assert w in msg, (w, msg)


def test_spec_file_errors(tmp_path):
    with pytest.raises(SpecError, match="no such file"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[fixed\nduration_s = 3")
    with pytest.raises(SpecError, match="malformed TOML"):
        load_spec(bad)


def test_examples_parse_and_first_is_small():
    files = sorted((ROOT / "examples" / "campaigns").glob("*.toml"))
    assert len(files) >= 4
    specs = [load_spec(f) for f in files]
    first = specs[0]
    runs = first.expand()
    assert len(runs) == 4
    assert sum(r.params.stop_time_s for r in runs) <= 4 * 40.0 + 1e-9
    for s in specs:
        assert s.expand(1)


def test_expansion_is_deterministic_and_draws_are_independent_of_n():
    s1, s2 = parse_spec(TINY), parse_spec(TINY)
    a, b = s1.expand(5), s2.expand(5)
    assert [r.params for r in a] == [r.params for r in b]
    assert len(a) == 10 and len({r.run_id for r in a}) == 10
    # draw d does not depend on N
    assert [r.params for r in s1.expand(3)] == [r.params for r in a[:6]]
    # common random numbers: both cells of a draw share seed, fault time, helix
    for d in range(5):
        c0, c1 = a[2 * d].params, a[2 * d + 1].params
        assert (c0.seed, c0.fault_time_s, c0.helix_radius_m) == (c1.seed, c1.fault_time_s, c1.helix_radius_m)
        assert (c0.fault_mode, c1.fault_mode) == ("none", "zero")
    # draws differ from each other, and another campaign seed changes them
    assert len({r.params.seed for r in a}) == 5
    other = parse_spec({**TINY, "campaign": {**TINY["campaign"], "seed": 6}}).expand(5)
    assert [r.params.seed for r in other] != [r.params.seed for r in a]
    lo, hi = TINY["random"]["fault_time_s"]["uniform"]
    assert all(lo <= r.params.fault_time_s <= hi for r in a)


def test_cases_times_grid():
    raw = {**TINY, "case": [{"label": "nis"}, {"label": "paper", "detector_mode": "paper"}]}
    s = parse_spec(raw)
    assert s.cell_labels == ["nis, fault_mode=none", "nis, fault_mode=zero",
                             "paper, fault_mode=none", "paper, fault_mode=zero"]
    runs = s.expand(2)
    assert [r.params.detector_mode for r in runs[:4]] == ["nis", "nis", "paper", "paper"]
    assert [r.case_label for r in runs[:4]] == ["nis", "nis", "paper", "paper"]
    assert len({r.params.seed for r in runs[:4]}) == 1


def test_run_params_map_to_loop_config_and_scenario():
    p = make_params({"mass_factor": 1.1, "inertia_factor": 0.9, "drag_factor": 1.2, "trajectory": "hover",
                     "wind_x_m_s": 1.5, "Q4": 1e-4, "stuck_count": 3, "fault_time_s": 12.345})
    cfg = p.loop_config()
    assert cfg.truth_params.m == pytest.approx(1.1 * cfg.model_params.m)
    assert cfg.truth_params.Ix == pytest.approx(0.9 * cfg.model_params.Ix)
    assert cfg.tuning.Q4 == 1e-4 and cfg.detector.stuck_count == 3
    assert p.fault_time == pytest.approx(12.35)      # the onset sample
    scn = p.scenario()
    fp = scn.fmu_parameters()
    assert fp["Quadrotor"]["m"] == cfg.truth_params.m and fp["Quadrotor"]["wind_x"] == 1.5
    assert fp["FTCEKF"]["q_preset"] == "custom" and fp["FTCEKF"]["Q4"] == 1e-4
    assert fp["SMC"]["hover_z"] == 1.0
    assert not make_params({"gust_sigma_m_s": 0.5}).fmu_expressible()[0]
    assert not make_params({"trajectory": "figure8"}).fmu_expressible()[0]
    with pytest.raises(SpecError, match="not expressible"):
        make_params({"trajectory": "line"}).scenario()


@pytest.mark.parametrize("traj", ["figure8", "line"])
def test_extra_references_have_consistent_derivatives(traj):
    ref = make_params({"trajectory": traj, "helix_climb_m_s": 0.3}).reference()
    h = 1e-5
    for t in (0.7, 3.1, 11.0):
        p0, v0, a0 = (np.array(v) for v in ref.evaluate(t)[:3])
        pp, vp, _ = (np.array(v) for v in ref.evaluate(t + h)[:3])
        pm, vm, _ = (np.array(v) for v in ref.evaluate(t - h)[:3])
        assert np.allclose((pp - pm) / (2 * h), v0, atol=1e-6)
        assert np.allclose((vp - vm) / (2 * h), a0, atol=1e-5)


# ----------------------------------------------------------------- core recording and metrics
def test_record_filters_changes_nothing_and_matches_the_active_filter():
    p = make_params({"duration_s": 8.0, "fault_time_s": 6.0})
    cfg = p.loop_config()
    a = simulate(cfg)
    b = simulate(cfg, record_filters=True)
    assert np.array_equal(a.x_hat, b.x_hat) and np.array_equal(a.x_true, b.x_true)
    td = b.detection_time_s
    assert td is not None and 6.0 <= td < 6.5
    before = b.t < td - 1e-9
    after = b.t >= td - 1e-9
    assert np.array_equal(b.extra["x_cekf1"][before], b.x_hat[before])
    assert np.array_equal(b.extra["x_cekf2"][after], b.x_hat[after])
    assert not np.array_equal(b.extra["x_cekf2"][before], b.x_hat[before])
    assert b.extra["detector_reason"]


def test_completions_match_brute_force():
    rng = np.random.default_rng(0)
    fail = rng.random((6, 200)) < 0.6
    for p in (1, 2, 3, 5):
        c = _completions(fail, p)
        for i in range(6):
            for k in range(200):
                want = k >= p - 1 and fail[i, k - p + 1:k + 1].all()
                assert c[i, k] == want


def test_flight_metrics_on_synthetic_arrays():
    p = make_params({"duration_s": 60.0, "fault_time_s": 20.0, "arming_delay_s": 5.0})
    t = np.arange(6001) * 0.01
    xt = np.zeros((6001, 12))
    xh = np.zeros((6001, 12))
    xh[:, 0] = np.where(t > 20.0 + 1e-9, np.radians(2.0), np.radians(1.0))   # roll error 1 deg then 2 deg
    stat = np.full(6001, 3.0)
    stat[(t >= 20.0) & (t < 20.2)] = 50.0                                     # the statistic jumps at the fault
    m = flight_metrics(p, t, xt, {"ftcekf": xh, "cekf1": None, "cekf2": xh}, stat, True, "completed", 20.03,
                       "stuck")
    assert m["detected"] and not m["false_alarm"] and not m["missed"]
    assert m["detection_delay_s"] == pytest.approx(0.03)
    assert m["rmse_ftcekf_nominal_roll_deg"] == pytest.approx(1.0)
    assert m["rmse_ftcekf_post30_roll_deg"] == pytest.approx(2.0)
    assert m["rmse_ftcekf_post15_pitch_deg"] == 0.0
    assert math.isnan(m["rmse_cekf1_post30_roll_deg"]) and not m["cekf1_finite"]
    assert m["exposure_h"] == pytest.approx(15.0 / 3600.0)
    assert m["stat_max_pre"] == 3.0 and m["stat_max_post1s"] == 50.0
    # NIS ROC: 50 exceeds every upper threshold -> delay (persistence 3) 0.02 s, no false alarm
    for i in range(len(NIS_PFA_GRID)):
        assert math.isnan(m[f"roc_nis_{i}_fa_s"])
        assert m[f"roc_nis_{i}_delay_s"] == pytest.approx(0.02)
    # no fault: a declaration is a false alarm, exposure up to it
    q = make_params({"duration_s": 60.0, "fault_mode": "none"})
    m = flight_metrics(q, t, xt, {"ftcekf": xh}, stat, True, "completed", 20.0, "nis_upper")
    assert m["false_alarm"] and not m["detected"] and math.isnan(m["detection_delay_s"])
    assert m["exposure_h"] == pytest.approx(15.0 / 3600.0)
    assert math.isnan(m["rmse_ftcekf_post30_roll_deg"])
    assert m["roc_nis_0_fa_s"] == pytest.approx(20.02)
    # on a delayed horizon: told apart on the reading's validity time, the delay on flight time
    m = flight_metrics(p, t, xt, {"ftcekf": xh}, stat, True, "completed", 20.03, "stuck", detection_known_s=20.13)
    assert m["detected"] and m["detection_delay_s"] == pytest.approx(0.13)
    assert m["detection_validity_delay_s"] == pytest.approx(0.03)
    m = flight_metrics(p, t, xt, {"ftcekf": xh}, stat, True, "completed", 19.95, "stuck", detection_known_s=20.05)
    assert m["false_alarm"] and not m["detected"] and math.isnan(m["detection_delay_s"])


def test_run_task_records_an_error_instead_of_raising():
    task = task_of(parse_spec(TINY).expand(1)[0])
    task["params"]["mass_factor"] = -1.0
    rec = run_task(task)
    assert rec["metrics"]["error"] and rec["metrics"]["completed"] is False


# ----------------------------------------------------------------- execution
@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("camp") / "local"
    o = execute(parse_spec(TINY), out, workers=2, progress=False, echo=lambda s: None)
    return out, o


def test_local_execution_streams_runs_and_table(local_campaign):
    out, o = local_campaign
    assert (o.total, o.ran, o.already_done, o.failed) == (4, 4, 0, 0)
    files = sorted((out / "runs").glob("*.json"))
    assert [f.stem for f in files] == ["d00000-c000", "d00000-c001", "d00001-c000", "d00001-c001"]
    import pyarrow.parquet as pq
    tab = pq.read_table(out / "runs.parquet")
    assert tab.num_rows == 4 and sorted(tab.column("run_id").to_pylist()) == [f.stem for f in files]
    assert (out / "runs.csv").read_text().count("\n") == 5
    cols = load_columns(out)
    assert cols["completed"].all()
    zero = cols["fault_mode"] == "zero"
    assert cols["detected"][zero].all() and not cols["false_alarm"].any()
    assert np.all(cols["detection_delay_s"][zero] > 0) and np.all(cols["detection_delay_s"][zero] < 0.5)
    man = json.loads((out / "campaign.json").read_text())
    assert man["n_runs"] == 4 and man["draws"] == 2


def test_in_process_equals_worker_processes(local_campaign, tmp_path):
    out, _ = local_campaign
    execute(parse_spec(TINY), tmp_path / "seq", workers=1, progress=False, echo=lambda s: None)
    assert _metrics(tmp_path / "seq") == _metrics(out)


def test_dask_local_cluster(local_campaign, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    out, _ = local_campaign
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        o = execute(parse_spec(TINY), tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False,
                    echo=lambda s: None)
        with distributed.Client(cluster.scheduler_address) as c:
            n_workers = len(c.scheduler_info()["workers"])
    assert n_workers == 2 and o.ran == 4
    recs = [json.loads(f.read_text()) for f in (tmp_path / "dask" / "runs").glob("*.json")]
    assert len({r["metrics"]["worker"] for r in recs}) >= 1
    assert all(r["metrics"]["worker"].split(":")[1] != str(os.getpid()) for r in recs)
    assert _metrics(tmp_path / "dask") == _metrics(out)


def test_bad_scheduler_address(tmp_path):
    with pytest.raises(CampaignError, match="cannot connect"):
        execute(parse_spec(TINY), tmp_path / "x", scheduler="tcp://127.0.0.1:1", progress=False,
                echo=lambda s: None)


def test_interrupt_and_resume(local_campaign, tmp_path):
    out, _ = local_campaign
    spec = parse_spec(TINY)
    d = tmp_path / "resume"
    with pytest.raises(CampaignInterrupted) as exc:
        execute(spec, d, workers=1, progress=False, stop_after=3, echo=lambda s: None)
    assert (exc.value.done, exc.value.total) == (3, 4)
    assert len(list((d / "runs").glob("*.json"))) == 3
    assert load_columns(d)["run_id"].size == 3             # the table holds the finished runs
    with pytest.raises(CampaignError, match="--resume"):
        execute(spec, d, workers=1, progress=False, echo=lambda s: None)
    o = execute(spec, d, workers=1, progress=False, resume=True, echo=lambda s: None)
    assert (o.already_done, o.ran) == (3, 1)
    assert _metrics(d) == _metrics(out)
    # growing the campaign keeps the old draws
    o = execute(spec, d, draws=3, workers=1, progress=False, resume=True, echo=lambda s: None)
    assert (o.already_done, o.ran, o.total) == (4, 2, 6)
    # a changed spec is refused
    changed = parse_spec({**TINY, "fixed": {**TINY["fixed"], "duration_s": 9.0}})
    with pytest.raises(CampaignError, match="spec changed"):
        execute(changed, d, workers=1, progress=False, resume=True, echo=lambda s: None)


def test_damaged_run_file_is_rerun(local_campaign, tmp_path):
    import shutil
    out, _ = local_campaign
    d = tmp_path / "damaged"
    shutil.copytree(out, d)
    (d / "runs" / "d00001-c000.json").write_text('{"run_id": "d00001-c0')
    o = execute(parse_spec(TINY), d, workers=1, progress=False, resume=True, echo=lambda s: None)
    assert (o.already_done, o.ran) == (3, 1)
    assert _metrics(d) == _metrics(out)


def test_cli_killed_then_resumed(local_campaign, tmp_path):
    """A real interruption: SIGKILL the CLI after its first finished run, then --resume."""
    out, _ = local_campaign
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(_toml(TINY))
    d = tmp_path / "cli"
    cmd = [*FTCEKF, "campaign", str(spec_file), "--out", str(d), "--workers", "1",
           "--runs", "4", "--quiet", "--no-report"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.time()
    while time.time() - t0 < 120 and proc.poll() is None:
        if (d / "runs").is_dir() and any((d / "runs").glob("*.json")):
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    n_before = len(list((d / "runs").glob("*.json")))
    assert 1 <= n_before < 8
    r = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"8 runs ({n_before} already on disk, {8 - n_before} to fly)" in r.stdout
    got = _metrics(d)
    assert len(got) == 8
    ref = _metrics(out)
    assert {k: got[k] for k in ref} == ref


def test_cli_bad_spec_exit_2(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[fixed]\nmass_facter = 1.1\n")
    r = subprocess.run([*FTCEKF, "campaign", str(f), "--out", str(tmp_path / "o")],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "mass_facter" in r.stderr
    r = subprocess.run([*FTCEKF, "campaign", str(f), "--out", str(tmp_path / "o"),
                        "--workers", "2", "--scheduler", "tcp://x:1"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "exclusive" in r.stderr


# ----------------------------------------------------------------- statistics and report
def _synthetic():
    """10 runs: 4 nominal (one false alarm), 6 gyro faults (5 detected, 1 missed)."""
    n = 10
    fault = np.array([False] * 4 + [True] * 6)
    cols = {
        "run_id": np.array([f"r{i}" for i in range(n)], dtype=object),
        "cell": np.array([0.0] * 4 + [1.0] * 6),
        "cell_label": np.array(["nominal"] * 4 + ["zero"] * 6, dtype=object),
        "completed": np.ones(n, bool),
        "error": np.array([""] * n, dtype=object),
        "false_alarm": np.array([False, True, False, False] + [False] * 6),
        "fault_is_gyro": fault,
        "fault_time_s_eff": np.where(fault, 30.0, np.nan),
        "detected": np.array([False] * 4 + [True] * 5 + [False]),
        "missed": np.array([False] * 9 + [True]),
        "detection_delay_s": np.array([np.nan] * 4 + [0.03, 0.04, 0.05, 0.10, 0.30, np.nan]),
        "exposure_h": np.full(n, 0.5),
        "detector_reason": np.array([""] * 4 + ["stuck"] * 4 + ["nis_lower", ""], dtype=object),
        "wall_time_s": np.full(n, 2.0),
        "rmse_ftcekf_post30_roll_deg": np.array([np.nan] * 4 + [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    }
    return cols


def test_detection_statistics_on_a_synthetic_table():
    cols = _synthetic()
    g = S.groups(cols)
    assert [lab for lab, _ in g] == ["nominal", "zero"]
    d0 = S.detection_summary(cols, g[0][1])
    assert (d0["runs"], d0["false_alarms"], d0["nominal_runs"]) == (4, 1, 4)
    assert d0["exposure_h"] == 2.0 and d0["false_alarms_per_h"] == 0.5
    assert d0["false_alarms_per_h_upper95"] == pytest.approx(4.7439 / 2.0, rel=1e-3)   # Poisson k = 1
    d1 = S.detection_summary(cols, g[1][1])
    assert (d1["gyro_fault_runs"], d1["detected"], d1["missed"]) == (6, 5, 1)
    assert d1["delay_s"]["median"] == 0.05 and d1["delay_s"]["max"] == 0.30
    assert d1["reasons"] == {"stuck": 4, "nis_lower": 1}
    assert S.poisson_upper95(0, 100.0) == pytest.approx(2.9957 / 100.0, rel=1e-3)
    assert S.poisson_upper95(0, 0.0) is None


def test_rmse_statistics_on_a_synthetic_table():
    cols = _synthetic()
    r = S.rmse_summary(cols, np.arange(4, 10), estimators=("ftcekf",), windows=("post30",))
    d = r["ftcekf"]["post30"]["roll"]
    assert d["n"] == 6 and d["mean"] == 3.5
    assert d["std"] == pytest.approx(np.std([1, 2, 3, 4, 5, 6], ddof=1))
    assert d["p95"] == pytest.approx(np.percentile([1, 2, 3, 4, 5, 6], 95))
    assert r["ftcekf"]["post30"]["pitch"]["n"] == 0          # a missing column: no values


def test_roc_on_a_synthetic_table():
    n = 4
    cols = {"detector_mode": np.array(["nis"] * n, dtype=object), "fault_is_gyro": np.array([False, False, True, True]),
            "fault_time_s_eff": np.array([np.nan, np.nan, 30.0, 30.0]), "end_time_s": np.full(n, 65.0),
            "arming_delay_s": np.full(n, 5.0)}
    for i in range(len(NIS_PFA_GRID)):
        loose = i < 3
        cols[f"roc_nis_{i}_fa_s"] = np.array([10.0 if loose else np.nan, np.nan, np.nan, np.nan])
        cols[f"roc_nis_{i}_delay_s"] = np.array([np.nan, np.nan, 0.1, 0.2 if i < 8 else 3.0])
    r = S.roc(cols, horizon_s=1.0)["nis"]
    pts = r["points"]
    assert pts[0]["p_fa"] == 0.25 and pts[5]["p_fa"] == 0.0
    assert pts[0]["false_alarms_per_h"] == pytest.approx(1 / ((60 + 60 + 25 + 25) / 3600))
    assert pts[5]["p_d"] == 1.0 and pts[9]["p_d"] == 0.5


def test_report_files(local_campaign):
    from cosim.studies.campaign.report import write_report
    out, _ = local_campaign
    path = write_report(out)
    text = path.read_text()
    for png in ("delay_hist.png", "rmse.png", "roc.png", "stat_pre.png"):
        assert (out / png).stat().st_size > 1000
        assert f"({png})" in text
    assert "fault_mode=zero" in text and "CEKF2" in text
    s = json.loads((out / "summary.json").read_text())
    assert [c["label"] for c in s["cells"]] == ["fault_mode=none", "fault_mode=zero"]
    assert s["cells"][1]["detection"]["detected"] == 2
    (rc,) = s["roc_by_case"]                       # no [[case]]: one pooled ROC group
    assert rc["label"] == "all" and rc["roc"]["nis"]["runs"] == 4
    assert rc["roc"]["nis"]["points"][0]["gyro_fault_runs"] == 2


def test_hover_dead_gyro_summary(tmp_path):
    raw = {"campaign": {"name": "hover", "runs": 1, "seed": 1},
           "fixed": {"duration_s": 9.0, "trajectory": "hover", "fault_time_s": 6.0, "fault_mode": "zero",
                     "feedback": "truth"},      # a steady hover: the true rates are ~0
           "case": [{"label": "default"}, {"label": "upper tail only", "stuck_count": 0, "pfa_lower": 0.0}]}
    execute(parse_spec(raw), tmp_path / "h", workers=2, progress=False, echo=lambda s: None)
    h = S.hover_dead_gyro(load_columns(tmp_path / "h"))
    assert set(h) == {"default", "upper tail only"}
    assert h["default"]["detected"] == 1                 # the stuck check sees the exact zeros
    assert h["upper tail only"]["detected"] == 0 and h["upper tail only"]["missed"] == 1


@pytest.mark.fmu
def test_verify_fmu_bit_identical(tmp_path, fmu_dir):
    raw = {"campaign": {"name": "v", "runs": 2, "seed": 3},
           "fixed": {"duration_s": 7.0, "fault_time_s": 6.0, "wind_x_m_s": 1.0},
           "random": {"mass_factor": {"uniform": [0.9, 1.1]}, "helix_radius_m": {"uniform": [1.0, 3.0]}},
           "grid": {"trajectory": ["helix", "figure8"]}}
    spec = parse_spec(raw)
    execute(spec, tmp_path, workers=1, progress=False, echo=lambda s: None)
    v = verify_fmu(spec, tmp_path, 1, fmu_dir, echo=lambda s: None)
    assert v["expressible_runs"] == 2 and sum(v["not_expressible"].values()) == 2
    (e,) = v["runs"]
    assert e["arrays_bit_identical"] and e["metrics_differing"] == {} and e["campaign_record_differing"] == {}
    assert v["all_identical"]


def test_resume_after_code_change_warns(local_campaign, tmp_path):
    import shutil
    out, _ = local_campaign
    d = tmp_path / "code"
    shutil.copytree(out, d)
    man = json.loads((d / "campaign.json").read_text())
    man["code_digest"] = "0" * 16
    (d / "campaign.json").write_text(json.dumps(man))
    (d / "runs" / "d00001-c001.json").unlink()
    said = []
    execute(parse_spec(TINY), d, workers=1, progress=False, resume=True, echo=said.append)
    assert any("code changed" in s for s in said)
    man = json.loads((d / "campaign.json").read_text())
    assert man["code_digest_history"] == ["0" * 16] and man["code_digest"] != "0" * 16


def test_monitor_mode_spec_and_metrics():
    with pytest.raises(SpecError, match="monitor_mode"):
        make_params({"monitor_mode": "nis"})                 # the acting detector's own mode
    with pytest.raises(SpecError, match="monitor_mode = 'likelihood', allowed: none, nis, paper"):
        parse_spec({"fixed": {"monitor_mode": "likelihood"}})
    p = make_params({"duration_s": 10.0, "fault_time_s": 8.0, "fault_mode": "zero", "monitor_mode": "paper"})
    assert p.monitor().mode == "paper" and p.monitor().mu == p.mu
    rec = run_task({"run_id": "d0-c0", "draw": 0, "cell": 0, "cell_label": "x", "params_hash": "",
                    "params": p.to_dict()})
    m = rec["metrics"]
    assert m["error"] == ""
    assert m["detected"] and m["detection_delay_s"] == pytest.approx(0.04)      # stuck check, 3 x 3 samples
    # the paper test as printed false-alarms on a healthy gyro (docs/campaigns.md) -- measured, not assumed:
    assert m["monitor_false_alarm"] == (m["monitor_detection_time_s"] < 8.0)
    assert m["monitor_detector_reason"] == "likelihood"
    assert "roc_paper_0_fa_s" in m and "roc_nis_0_fa_s" in m
    cols = {k: np.array([v]) if not isinstance(v, str) else np.array([v], dtype=object) for k, v in
            {**p.to_dict(), **m, "cell": 0, "cell_label": "x", "run_id": "d0-c0"}.items()}
    s = S.summarize(cols)
    assert s["cells"][0]["monitor"]["mode"] == "paper"
    assert s["cells"][0]["monitor"]["detection"]["false_alarms"] == int(m["monitor_false_alarm"])
    assert set(s["roc_by_case"][0]["roc"]) == {"nis", "paper"}


# ----------------------------------------------------------------- every sensor (issue 13)
def _events(*decl):
    return [{"event": "declared", "sensor": s, "time_s": t, "test": test} for s, t, test in decl]


def test_sensor_metrics_isolation_delay_false_alarms():
    from cosim.studies.campaign.metrics import sensor_metrics
    p = make_params({"duration_s": 60.0, "fault_sensor": "gps", "fault_mode": "zero", "fault_time_s": 20.0})
    t = np.arange(0, 6001) * 0.01
    xt = np.zeros((len(t), 12))
    xh = np.zeros((len(t), 12))
    xh[:, 6] = t * 0.1                                       # position error 0.1 m/s
    m = sensor_metrics(p, t, xt, xh, _events(("gps_vel", 20.05, "nis_upper"), ("gps_pos", 20.02, "stuck")), True)
    assert m["declared_after"] == "gps_pos+gps_vel" and m["isolation_correct"] and not m["ft_false_alarm"]
    assert m["fault_detection_delay_s"] == pytest.approx(0.02) and m["declared_gps_pos_test"] == "stuck"
    assert m["pos_err_tf10_m"] == pytest.approx(3.0) and m["pos_err_tf30_m"] == pytest.approx(5.0)
    assert not m["crashed"]
    # the receiver: one channel alone counts as right; another sensor does not
    assert sensor_metrics(p, t, xt, xh, _events(("gps_pos", 20.02, "stuck")), True)["isolation_correct"]
    w = sensor_metrics(p, t, xt, xh, _events(("gps_pos", 20.02, "stuck"), ("mag", 21.0, "nis_upper")), False)
    assert not w["isolation_correct"] and w["ft_false_alarm"] and w["ft_false_alarm_tests"] == "mag:nis_upper"
    assert w["crashed"]
    # a declaration of the failed sensor before the onset is a false alarm, not a detection
    q = make_params({"duration_s": 60.0, "fault_sensor": "mag", "fault_mode": "stuck", "fault_time_s": 20.0})
    e = sensor_metrics(q, t, xt, xh, _events(("mag", 10.0, "nis_upper")), True)
    assert e["ft_false_alarm"] and not e["fault_detected"] and not e["isolation_correct"]
    assert e["declared_after"] == "none" and math.isnan(e["fault_detection_delay_s"])
    # nominal flight: any declaration is a false alarm
    n = make_params({"duration_s": 60.0, "fault_mode": "none"})
    assert sensor_metrics(n, t, xt, xh, _events(("gyro", 30.0, "nis_lower")), True)["ft_false_alarms"] == 1
    assert sensor_metrics(n, t, xt, xh, [], True)["ft_false_alarms"] == 0
    # delayed fusion (estimator_fmu.delay): events carry the flight time they came (known_s); the
    # arrival watch's gyro event comes first with a later validity time than the core's NIS one
    g = make_params({"duration_s": 60.0, "fault_sensor": "gyro", "fault_mode": "zero", "fault_time_s": 20.0})
    ev = [{"event": "declared", "sensor": "gyro", "time_s": 20.04, "test": "stuck", "known_s": 20.04},
          {"event": "declared", "sensor": "gyro", "time_s": 20.02, "test": "nis_upper", "known_s": 20.12}]
    d = sensor_metrics(g, t, xt, xh, ev, True)
    assert d["fault_detection_delay_s"] == pytest.approx(0.04)
    assert d["fault_detection_validity_delay_s"] == pytest.approx(0.02)
    assert d["declared_gyro_time_s"] == 20.02 and d["declared_gyro_test"] == "nis_upper"
    # a latent receiver (realistic: 0.1 s): the fault acts on the output, and the sample delivered
    # at the onset is valid 0.1 s before it; its declaration on that validity time is a detection
    r = make_params({"duration_s": 60.0, "noise": "realistic", "fault_sensor": "gps_pos", "fault_mode": "zero",
                     "fault_time_s": 20.05})
    ev = [{"event": "declared", "sensor": "gps_pos", "time_s": 20.0, "test": "nis_upper", "known_s": 20.1}]
    d = sensor_metrics(r, t, xt, xh, ev, True)
    assert d["fault_detected"] and d["isolation_correct"] and not d["ft_false_alarm"]
    assert d["fault_detection_delay_s"] == pytest.approx(0.05)
    assert d["fault_detection_validity_delay_s"] == pytest.approx(0.05)
    early = [{"event": "declared", "sensor": "gps_pos", "time_s": 19.9, "test": "nis_upper", "known_s": 20.0}]
    assert sensor_metrics(r, t, xt, xh, early, True)["ft_false_alarm"]       # before its first faulty reading
    assert sensor_metrics(r, t, xt, xh, [dict(ev[0], sensor="mag")], True)["ft_false_alarm"]   # not the GPS's


def test_gps_receiver_and_second_fault_params():
    p = make_params({"fault_sensor": "gps", "fault_mode": "bias", "fault_magnitude": 5.0, "fault_time_s": 30.0,
                     "fault2_sensor": "gyro", "fault2_mode": "zero", "fault2_time_s": 60.0,
                     "stop_after_fault_s": 30.0, "fault_tolerance": "on", "ft_pfa_upper": 1e-6,
                     "monitor_gps_vel": False})
    assert [(f.sensor, f.mode, f.t_fault_s, f.magnitude) for f in p.loop_config().faults] == [
        ("gps_pos", "bias", 30.0, 5.0), ("gps_vel", "bias", 30.0, 5.0), ("gyro", "zero", 60.0, 1.0)]
    assert p.stop_time_s == pytest.approx(90.0) and p.failed_sensors == ("gps_pos", "gps_vel")
    ft = p.loop_config().fault_tolerance
    assert ft.enabled is True and ft.mag.pfa_upper == 1e-6 and not ft.gps_vel.enabled and ft.gps_pos.enabled
    scn = p.scenario()                    # [[fault]] = Scenario.fault + Scenario.extra_faults
    assert scn.fault.sensor == "gps" and [f.sensor for f in scn.extra_faults] == ["gyro"]
    fp = scn.fmu_parameters()
    assert fp["FTCEKF"]["pfa_upper_mag"] == 1e-6 and fp["FTCEKF"]["monitor_gps_vel"] is False
    assert [f["sensor"] for f in json.loads(fp["Sensors"]["extra_faults"])] == ["gps_vel", "gyro"]
    with pytest.raises(SpecError, match="fault2_sensor"):
        make_params({"fault_mode": "none", "fault2_sensor": "mag"})
    from cosim.studies.campaign.params import check_value
    with pytest.raises(SpecError, match="monitor_mag"):
        check_value("monitor_mag", "yes", "x")
    assert check_value("monitor_mag", False, "x") is False
    with pytest.raises(SpecError, match="fault_tolerance"):
        check_value("fault_tolerance", "maybe", "x")


def test_run_task_scores_the_failed_sensor():
    p = make_params({"duration_s": 12.0, "fault_sensor": "mag", "fault_mode": "stuck", "fault_time_s": 8.0,
                     "fault_tolerance": "on"})
    m = run_task({"run_id": "x", "params": p.to_dict()})["metrics"]
    assert m["error"] == "" and m["declared_after"] == "mag" and m["isolation_correct"]
    assert 0.0 < m["fault_detection_delay_s"] <= 0.1 and m["declared_mag_test"] == "stuck"
    assert json.loads(m["ft_events"])[0]["sensor"] == "mag"
    assert not m["detected"]          # the gyro detector's own column keeps its meaning


CRASH_SPEC = {      # issue 15: every run crashes before any detection (the layer off: the old estimator)
    "campaign": {"name": "all-crash", "runs": 2, "seed": 3},
    "fixed": {"duration_s": 40.0, "trajectory": "hover", "fault_sensor": "mag", "fault_mode": "stuck",
              "fault_time_s": 30.0, "fault_tolerance": "off"},
    "grid": {"mass_factor": [1.0, 1.08]},
}


def test_all_crashed_campaign_gets_its_report(tmp_path):
    from click.testing import CliRunner
    from cosim.cli import main
    f = tmp_path / "crash.toml"
    f.write_text(_toml(CRASH_SPEC))
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["campaign", str(f), "--out", str(out), "--workers", "1", "--quiet"])
    assert r.exit_code == 0, r.output
    cols = load_columns(out)
    assert not cols["completed"].any() and not cols["fault_detected"].any()      # the mix issue 15 names
    assert np.isnan(cols["rmse_ftcekf_post30_roll_deg"]).all()
    text = (out / "report.md").read_text()
    assert "| mag | stuck | 4 | 4 | 0 |" in text and "Figures not drawn" not in text
    (out / "report.md").unlink()
    r = CliRunner().invoke(main, ["campaign-report", str(out)])
    assert r.exit_code == 0 and (out / "report.md").exists(), r.output


def test_report_internal_failure_is_not_bad_input(tmp_path, monkeypatch):
    from click.testing import CliRunner
    from cosim.cli import main
    out = tmp_path / "o"
    execute(parse_spec(TINY), out, draws=1, workers=1, progress=False, echo=lambda s: None)
    monkeypatch.setattr(S, "summarize", lambda cols: 1 / 0)
    r = CliRunner().invoke(main, ["campaign-report", str(out)])
    # exit 1 (an internal failure, not the bad-input 2) with one line naming the reason
    assert r.exit_code == 1, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ftcekf: error: ") and "Traceback" not in r.stderr
    assert "ZeroDivisionError" in lines[0] and "statistics" in lines[0]


def test_sensor_summary_on_a_synthetic_table():
    n = 6
    cols = {
        "run_id": np.array([f"r{i}" for i in range(n)], dtype=object),
        "error": np.array([""] * n, dtype=object),
        "fault_sensor": np.array(["gps"] * 3 + ["mag"] * 2 + ["gyro"], dtype=object),
        "fault_mode": np.array(["zero"] * 3 + ["bias"] * 2 + ["none"], dtype=object),
        "fault_time_s_eff": np.array([30.0] * 5 + [np.nan]),
        "crashed": np.array([False, True, False, False, False, False]),
        "fault_detected": np.array([True, True, False, True, True, False]),
        "fault_detection_delay_s": np.array([0.02, 0.05, np.nan, 0.03, 0.04, np.nan]),
        "isolation_correct": np.array([True, True, False, True, False, False]),
        "declared_after": np.array(["gps_pos+gps_vel", "gps_pos", "none", "mag", "gyro+mag", "none"], dtype=object),
        "ft_false_alarm": np.array([False, False, False, False, True, True]),
        "ft_false_alarms": np.array([0, 0, 0, 0, 1, 2.0]),
        "ft_false_alarm_tests": np.array(["", "", "", "", "gyro:nis_upper", "gps_pos:stuck,mag:nis_upper"],
                                         dtype=object),
        "ft_false_alarm_time_s": np.array([np.nan] * 4 + [31.0, 50.0]),
        "end_time_s": np.array([60.0, 40.0, 60.0, 60.0, 60.0, 200.0]),
        "arming_delay_s": np.full(n, 5.0),
        "rmse_ftcekf_post30_roll_deg": np.array([1.0, np.nan, 3.0, 0.5, 0.7, np.nan]),
        "pos_err_tf10_m": np.array([2.0, 4.0, 6.0, 0.1, 0.1, np.nan]),
        "ft_events": np.array(["", json.dumps([{"event": "cleared", "sensor": "gps_pos", "time_s": 40.0}]),
                               json.dumps([{"event": "cleared", "sensor": "mag", "time_s": 40.0}]), "", "", ""],
                              dtype=object),
    }
    sf = S.sensor_failure_summary(cols)
    assert [(e["sensor"], e["mode"]) for e in sf] == [("mag", "bias"), ("gps", "zero")]
    g = sf[1]
    assert g["runs"] == 3 and g["crashed"] == 1 and g["detected"] == 2 and g["isolation_correct"] == 2
    assert g["delay_s"]["median"] == pytest.approx(0.035) and g["rmse_post30_deg"]["roll"]["mean"] == 2.0
    assert g["pos_err_tf10_m"]["median"] == 4.0 and g["isolation"] == {"gps_pos+gps_vel": 1, "gps_pos": 1, "none": 1}
    assert sf[0]["false_alarm_tests"] == {"gyro:nis_upper": 1}
    assert g["readmitted"] == {"gps_pos": 1} and sf[0]["readmitted"] == {}      # only the failed sensor counts
    mat = S.isolation_matrix(sf)
    assert mat["total"] == {"gps": {"gps_pos+gps_vel": 1, "gps_pos": 1, "none": 1}}
    assert mat["all"]["mag"] == {"mag": 1, "gyro+mag": 1}
    nom = S.nominal_false_alarms(cols)
    assert nom["runs"] == 1 and nom["false_alarms"] == 2 and nom["by_test"] == {"gps_pos:stuck": 1, "mag:nis_upper": 1}
    assert nom["flight_hours"] == pytest.approx(195.0 / 3600.0)
