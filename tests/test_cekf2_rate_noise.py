"""CEKF2's own rate process noise (FilterTuning.Q2_cekf2, from Q2_cekf2_from_s on): the
filter without the gyro keeps its rates on the model once it has come in from X0.

Tiers: the tuning, the core FTCEKF (switch time, the fault-tolerance layer's dead-reckoning
inflation on top, state save / restore across the switch), FTCEKF.fmu's parameters, the
campaign key on both paths.
"""
from __future__ import annotations

import numpy as np
import pytest

from controller_fmu.smc import SMCController
from estimator_fmu.config import ConfigError, FaultToleranceConfig, FilterTuning
from estimator_fmu.ftcekf import FTCEKF
from plant_fmu.plant import PlantCore
from sensors_fmu.core import SensorSuite

TS = 0.01
Q2_SMALL = 6.72e-9          # Table 5's Q2 / 100 [(rad/s)^2 per step]


def test_tuning_q_diag_of_cekf2():
    base = FilterTuning()
    assert base.Q2_cekf2 == 0.0
    np.testing.assert_array_equal(base.q_diag_cekf2(), base.q_diag())     # 0: Q2 throughout
    t = FilterTuning(Q2_cekf2=Q2_SMALL)
    q, q2 = t.q_diag(), t.q_diag_cekf2()
    np.testing.assert_array_equal(q2[3:6], [Q2_SMALL] * 3)
    np.testing.assert_array_equal(np.delete(q2, [3, 4, 5]), np.delete(q, [3, 4, 5]))
    for name in ("Q2_cekf2", "Q2_cekf2_from_s"):
        with pytest.raises(ConfigError, match=f"{name}: must be >= 0"):
            FilterTuning(**{name: -1.0})


def _readings(n_steps: int, seed: int = 3):
    """n_steps of closed-loop readings and inputs (paper sensors, helix, SMC on a
    reference estimator), to feed several estimators the very same data."""
    plant, ctl, sens = PlantCore(), SMCController(), SensorSuite("paper", seed=seed)
    ref = FTCEKF()
    sens.measure(plant.state, 0)
    u, _ = ctl.step_tuple(tuple(ref.x_hat.tolist()), 0.0)
    out = []
    for k in range(1, n_steps + 1):
        assert plant.step(u, TS).value == ""
        sens.measure(plant.state, k)
        r = (sens.mag.tolist(), sens.gyro.tolist(), sens.gps_pos.tolist(), sens.gps_vel.tolist(),
             bool(sens.gps_new))
        out.append((r, tuple(u)))
        ref.step(*r, u, TS)
        u, _ = ctl.step_tuple(tuple(ref.x_hat.tolist()), k * TS)
    return out


@pytest.mark.parametrize("ft", [None, FaultToleranceConfig()], ids=["paper", "fault-tolerance"])
def test_cekf2_takes_its_rate_noise_at_its_time(ft):
    tun = FilterTuning(Q2_cekf2=Q2_SMALL, Q2_cekf2_from_s=0.05)
    est = FTCEKF(tun, fault_tolerance=ft)
    q, q2 = tun.q_diag(), tun.q_diag_cekf2()
    for k, (r, u) in enumerate(_readings(10), start=1):
        est.step(*r, u, TS)
        want = q2 if k * TS >= 0.05 - 1e-12 else q
        np.testing.assert_array_equal(est.cekf2.q_diag, want, err_msg=f"step {k}")
        np.testing.assert_array_equal(est.cekf1.q_diag, q)                  # CEKF1 keeps Q2
    if ft is not None:
        # GPS excluded: the dead-reckoning noise goes on top of CEKF2's own Q
        est._reconfigure(frozenset({"gps_pos", "gps_vel"}), est._k)
        cfg = est.fault_tolerance
        np.testing.assert_array_equal(est.cekf2.q_diag[3:6], [Q2_SMALL] * 3)
        np.testing.assert_allclose(est.cekf2.q_diag[6:12], np.r_[q[6:9] + cfg.dr_q3, q[9:12] + cfg.dr_q4])
        np.testing.assert_allclose(est.cekf1.q_diag[3:12], np.r_[q[3:6], q[6:9] + cfg.dr_q3, q[9:12] + cfg.dr_q4])


def test_default_leaves_cekf2_on_q2():
    est = FTCEKF()
    for r, u in _readings(5):
        est.step(*r, u, TS)
    np.testing.assert_array_equal(est.cekf2.q_diag, FilterTuning().q_diag())


@pytest.mark.parametrize("ft", [None, FaultToleranceConfig()], ids=["paper", "fault-tolerance"])
def test_state_saved_before_the_switch_restores_it(ft):
    """A state saved before Q2_cekf2_from_s switches in the restored estimator too, bit for bit."""
    tun = FilterTuning(Q2_cekf2=Q2_SMALL, Q2_cekf2_from_s=0.05)
    data = _readings(20)
    a = FTCEKF(tun, fault_tolerance=ft)
    for r, u in data[:3]:
        a.step(*r, u, TS)
    b = FTCEKF(tun, fault_tolerance=ft)
    b.set_state(a.get_state())
    for r, u in data[3:]:
        a.step(*r, u, TS)
        b.step(*r, u, TS)
    np.testing.assert_array_equal(a.cekf2.x, b.cekf2.x)
    np.testing.assert_array_equal(b.cekf2.q_diag, tun.q_diag_cekf2())
    c = FTCEKF(tun, fault_tolerance=ft)           # and one saved after it
    c.set_state(a.get_state())
    np.testing.assert_array_equal(c.cekf2.q_diag, tun.q_diag_cekf2())
    if ft is not None:            # a later reconfiguration keeps CEKF2's own rate noise
        c._reconfigure(frozenset({"gps_pos"}), c._k)
        np.testing.assert_array_equal(c.cekf2.q_diag[3:6], [Q2_SMALL] * 3)
    with pytest.raises(ValueError):
        FTCEKF(FilterTuning(), fault_tolerance=ft).set_state(a.get_state())


def test_slave_parameters():
    from fmi_support.slave_base import SlaveError
    from estimator_fmu.slave import FTCEKF as Slave
    from test_estimator_slave import make_slave
    s = make_slave(Q2_cekf2=Q2_SMALL, Q2_cekf2_from_s=0.0)
    np.testing.assert_array_equal(s.core.cekf2.q_diag[3:6], [Q2_SMALL] * 3)
    assert s.core.tuning.Q2_cekf2_from_s == 0.0
    assert make_slave().core.tuning.Q2_cekf2 == 0.0
    bad = Slave(instance_name="est")
    bad.Q2_cekf2 = -1.0
    bad.enter_initialization_mode()
    with pytest.raises(SlaveError, match="Q2_cekf2"):
        bad.exit_initialization_mode()


def test_campaign_key_reaches_both_paths():
    from cosim.studies.campaign.params import make_params, params_hash
    p = make_params({"Q2_cekf2": Q2_SMALL, "Q2_cekf2_from_s": 2.0})
    assert (p.tuning().Q2_cekf2, p.tuning().Q2_cekf2_from_s) == (Q2_SMALL, 2.0)
    est = p.scenario().parameters["FTCEKF"]
    assert (est["Q2_cekf2"], est["Q2_cekf2_from_s"]) == (Q2_SMALL, 2.0)
    assert "Q2_cekf2" not in make_params({}).scenario().parameters["FTCEKF"]
    assert params_hash(make_params({})) == params_hash(make_params({"Q2_cekf2": None}))
    assert params_hash(make_params({})) != params_hash(p)
