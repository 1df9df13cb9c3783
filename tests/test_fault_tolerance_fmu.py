"""Every-sensor fault tolerance through the built FTCEKF.fmu (fmpy FMU2Slave).

The FMU alone is driven with the readings and commands a core closed-loop flight
recorded (tests/test_fault_tolerance.py's ``fly``), so its outputs can be compared
with the core estimator's, step for step: the per-sensor fault flags, their test
codes, the active filter and the estimate.  The FMU state is taken and serialized
in the middle of a reconfiguration and restored into a fresh instance.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from cosim.fmi.archive import extract_fmu
from estimator_fmu.config import MONITORED_SENSORS
from estimator_fmu.monitor import FAULT_TESTS
from sensors_fmu.faults import FaultSpec
from test_fault_tolerance import TF, TS, _outage, fly

pytestmark = pytest.mark.fmu

READINGS = ["mag_x", "mag_y", "mag_z", "gyro_x", "gyro_y", "gyro_z",
            "gps_x", "gps_y", "gps_z", "gps_vx", "gps_vy", "gps_vz"]
OUT_INT = [f"fault_{s}" for s in MONITORED_SENSORS] + [f"fault_test_{s}" for s in MONITORED_SENSORS] \
    + ["active_mode", "active_sensors", "handover_reason"]


class Estimator:
    def __init__(self, fmu_dir, tmp, tag, initialize=True):
        path = fmu_dir / "FTCEKF.fmu"
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        d = extract_fmu(path, tmp / tag)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(d),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="FTCEKF")
        self.fmu.instantiate()
        # the core of these tests flies the start values: the paper preset (FTCEKF.fmu's own
        # default, auto, is robust: tests/test_options.py)
        self.fmu.setString([self.vr["preset"]], ["paper"])
        if initialize:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()

    def step(self, k, row):
        f, vr = self.fmu, self.vr
        vals = [*row[0], *row[1], *row[2], *row[3], *row[5]]
        f.setReal([vr[n] for n in READINGS + ["u1", "u2", "u3", "u4"]], [float(v) for v in vals])
        f.setBoolean([vr["gps_new"]], [bool(row[4])])
        f.doStep(currentCommunicationPoint=(k - 1) * TS, communicationStepSize=TS)      # raises if refused
        ints = dict(zip(OUT_INT, f.getInteger([vr[n] for n in OUT_INT])))
        hat = f.getReal([vr[n] for n in ("phi_hat", "theta_hat", "psi_hat", "x_hat", "y_hat", "z_hat",
                                         "sigma_x")])
        return ints, hat

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _run(est, inputs, k0=1):
    return [est.step(k, row) for k, row in enumerate(inputs[k0 - 1:], start=k0)]


@pytest.mark.parametrize("spec", [FaultSpec("mag", "stuck", t_fault_s=TF),
                                  FaultSpec("gyro", "zero", t_fault_s=TF),
                                  FaultSpec("gps_pos", "zero", t_fault_s=TF),
                                  FaultSpec("gps_vel", "nan", t_fault_s=TF)], ids=lambda s: s.sensor)
def test_each_sensor_declared_and_isolated_through_the_fmu(fmu_dir, tmp_path, spec):
    r = fly(TF + 1.0, [spec])
    core = r["est"]
    est = Estimator(fmu_dir, tmp_path, "a")
    out = _run(est, r["inputs"])
    est.free()
    ints, hat = out[-1]
    for s in MONITORED_SENSORS:
        assert ints[f"fault_{s}"] == (1 if s == spec.sensor else 0), (s, ints)
    assert FAULT_TESTS[ints[f"fault_test_{spec.sensor}"]] == core.events[0]["test"]
    assert ints["active_sensors"] == core.active_sensors and ints["active_mode"] == core.active_mode
    # the FMU is the core: the same estimate, bit for bit
    np.testing.assert_array_equal(hat[:6], core.x_hat[[0, 1, 2, 6, 7, 8]])
    # the flag rises at the declaration step and not before
    k_decl = int(round(core.events[0]["time_s"] / TS))
    flags = [o[0][f"fault_{spec.sensor}"] for o in out]
    assert flags[k_decl - 2] == 0 and flags[k_decl - 1] == 1


def test_gps_outage_flag_back_to_zero_on_readmission_through_the_fmu(fmu_dir, tmp_path):
    r = fly(23.0, edit=_outage(2, TF, TF + 3.0))
    core = r["est"]
    assert [e["event"] for e in core.events] == ["declared", "cleared"]
    est = Estimator(fmu_dir, tmp_path, "b")
    out = _run(est, r["inputs"])
    est.free()
    flags = np.array([o[0]["fault_gps_pos"] for o in out])
    sig = np.array([o[1][6] for o in out])
    k_on, k_off = (int(round(e["time_s"] / TS)) for e in core.events)
    assert flags[k_on - 2] == 0 and np.all(flags[k_on - 1:k_off - 1] == 1) and np.all(flags[k_off - 1:] == 0)
    assert sig[k_off - 2] > 5.0 * sig[k_on - 10]            # sigma_x shows the dead reckoning


@pytest.mark.parametrize("offset", [1, 2, 40])
def test_fmu_state_restored_mid_reconfiguration(fmu_dir, tmp_path, offset):
    # GPS receiver zero at TF: position declared at TF + 0.02, velocity at TF + 0.05;
    # the state is taken between the first failing test and the declarations, or after
    spec = [FaultSpec("gps_pos", "zero", t_fault_s=TF), FaultSpec("gps_vel", "zero", t_fault_s=TF)]
    r = fly(TF + 1.0, spec)
    k_snap = int(round(TF / TS)) + offset
    a = Estimator(fmu_dir, tmp_path, "c")
    _run(a, r["inputs"][:k_snap])
    blob = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
    rest_a = _run(a, r["inputs"], k_snap + 1)
    a.free()
    b = Estimator(fmu_dir, tmp_path, "d", initialize=False)
    b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(blob))
    rest_b = _run(b, r["inputs"], k_snap + 1)
    b.free()
    assert rest_a == rest_b
    assert rest_a[-1][0]["fault_gps_pos"] == 1 and rest_a[-1][0]["fault_gps_vel"] == 1


def test_fault_test_code_table_in_the_description(fmu_dir):
    md = read_model_description(str(fmu_dir / "FTCEKF.fmu"))
    desc = {v.name: v.description for v in md.modelVariables}
    for s in MONITORED_SENSORS:
        for i, name in enumerate(FAULT_TESTS):
            assert f"{i} = {name}" in desc[f"fault_test_{s}"]
    assert "1 = mag" in desc["active_sensors"] and "8 = gps_vel" in desc["active_sensors"]
    assert not math.isnan(len(desc["handover_reason"]))
