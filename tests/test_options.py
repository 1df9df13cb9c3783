"""The estimator's option schema (estimator_fmu.options) and its named presets.

* FTCEKF.fmu's parameters are the schema's options, in its order, and every variable of the
  0.1.0 modelDescription.xml (main 0070013, tests/data) is unchanged: name, value reference,
  causality, variability, type, start, unit, range; new variables are appended.
* Every option reaches the core: moving it from its start value changes the core's
  configuration (a test that fails when an option is dropped or renamed on the way).
* preset = paper is every start value; auto = robust; a value set (other than its start)
  overrides its preset entry; robust derives the GPS latency from the sensor profile and leaves
  the wind and gust states off without rotor drag, with a note.
* A state saved by 0.1.0 (no preset variable) still loads, as preset = paper.
"""
from __future__ import annotations

import math
import zipfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from estimator_fmu.options import BY_NAME, OPTIONS, START_VALUES
from estimator_fmu.presets import PRESET_GROUPS, ROBUST_FIXED, options_markdown, preset_values, resolve_preset
from estimator_fmu.slave import FTCEKF
from fmi_support.slave_base import SlaveError

REPO = Path(__file__).resolve().parents[1]
REFERENCE_MD = REPO / "tests" / "data" / "FTCEKF_modelDescription_0070013.xml"


def make(**params) -> FTCEKF:
    s = FTCEKF(instance_name="est")
    for k, v in params.items():
        setattr(s, k, v)
    s.setup_experiment(start_time=0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def _variables(root) -> dict[str, tuple]:
    out = {}
    for sv in root.find("ModelVariables"):
        child = sv[0]
        out[sv.get("name")] = (int(sv.get("valueReference")), sv.get("causality"), sv.get("variability"),
                               sv.get("initial"), child.tag, dict(child.attrib))
    return out


@pytest.mark.fmu
def test_model_description_keeps_every_0_1_0_variable(fmu_dir):
    with zipfile.ZipFile(fmu_dir / "FTCEKF.fmu") as z:
        now = _variables(ET.fromstring(z.read("modelDescription.xml")))
    old = _variables(ET.parse(REFERENCE_MD).getroot())
    changed = {n: (old[n], now.get(n)) for n in old if now.get(n) != old[n]}
    assert not changed, f"variables changed since 0.1.0: {changed}"
    new = [n for n in now if n not in old]
    assert new == ["preset"]
    assert min(now[n][0] for n in new) > max(v[0] for v in old.values())   # appended


def test_the_fmus_parameters_are_the_schema_in_its_order():
    s = FTCEKF(instance_name="est")
    params = [v.name for v in s.vars.values() if v.causality.name == "parameter"]
    assert params == [o.name for o in OPTIONS]
    for o in OPTIONS:
        assert getattr(s, o.name) == o.start and type(getattr(s, o.name)) is o.python_type()
        assert s._meta[o.name]["unit"] == (o.unit if o.kind == "real" else None)
        assert o.description and "\n" not in o.description


def test_docs_parameter_table_is_the_schema():
    # docs/estimator-fmu.md's generated block (tests/test_interop.py compares it with the built FMU)
    from cosim.studies.estimate import generated_block
    assert generated_block((REPO / "docs" / "estimator-fmu.md").read_text()).endswith(options_markdown())


# ---------------------------------------------------------------- every option reaches the core
def fingerprint(s: FTCEKF) -> str:
    """Everything the built core was configured with."""
    core = s.core
    inner = getattr(core, "core", core)
    parts = [inner.tuning, inner.detector.config, inner.fault_tolerance, inner.params, inner.scenario,
             inner.noise_profile, type(core).__name__,
             tuple(getattr(core, n, None) for n in ("latency_imu_steps", "latency_gps_steps",
                                                    "output_correction"))]
    return repr(parts)


#: a baseline in which every option acts: custom Q and R, every augmented state, the layer on,
#: a latency (the rest at their start values)
_BASE = dict(preset="paper", q_preset="custom", r_preset="custom", fault_tolerance="on",
             gyro_bias_states=True, mag_bias_states=True, disturbance_states=True, wind_states=True,
             gyro_scale_states=True, torque_gain_states=True, gust_states=True,
             process_rotor_drag_kd=1.0e-4, latency_gps_steps=3, Q2_cekf2=1e-9,
             R1=0.2, R2=0.01, R3=0.2, R4=0.2)
#: options that are not part of the core's configuration, with where they act instead
_NOT_IN_CONFIG = {"step_size_s": "the filter period of each doStep (tested in test_estimator_slave)",
                  "preset": "resolved into the other options (tested below)",
                  "drag_state": "exclusive with force_gain_states; moved in its own case below",
                  "force_gain_states": "exclusive with drag_state; moved in its own case below"}


def _moved(o) -> dict:
    """The baseline with ``o`` moved away from its value there."""
    if o.name == "r_preset":        # Table 5's R in place of the baseline's own: the Ri back at their start
        return {**_BASE, "r_preset": "table5", **{n: START_VALUES[n] for n in ("R1", "R2", "R3", "R4")}}
    if o.name == "wind_states":     # the gust states ride on the wind states
        return {**_BASE, "wind_states": False, "gust_states": False}
    return {**_BASE, o.name: _moved_value(o)}


def _moved_value(o) -> object:
    v = _BASE.get(o.name, o.start)
    if o.kind == "boolean":
        return not v
    if o.kind == "string":
        alternatives = {"mode": "cekf1", "q_preset": "optimized", "r_preset": "table5", "noise_profile": "realistic",
                        "gyro_model": "euler", "detector_mode": "paper", "paper_w_source": "predicted",
                        "fault_tolerance": "off"}
        return alternatives[o.name]
    if o.kind == "integer":
        hi = o.max if o.max is not None else math.inf
        return v + 1 if v + 1 <= hi else v - 1
    if o.name.endswith(("0_hat",)) or o.name in ("lsb_gyro_rad_s", "noise_std_gyro_rad_s", "lsb_mag_uT",
                                                 "noise_std_mag_uT", "saturation_gyro_rad_s", "nis_calibration_s"):
        return 0.05 if v != 0.05 else 0.1
    if o.name == "nis_gross_factor":
        return 5.0
    if o.name.startswith("pfa_") or o.name == "stuck_pfa":
        return v / 10.0 if v > 0.0 else 1e-6
    return v * 1.5 if v else 0.5


@pytest.mark.parametrize("opt", [o for o in OPTIONS if o.name not in _NOT_IN_CONFIG], ids=lambda o: o.name)
def test_every_option_reaches_the_core(opt):
    base = make(**_BASE)
    moved = make(**_moved(opt))
    assert fingerprint(moved) != fingerprint(base), f"{opt.name} does not reach the core's configuration"


def test_drag_and_force_gain_states_reach_the_core():
    plain = fingerprint(make(preset="paper"))
    assert fingerprint(make(preset="paper", drag_state=True)) != plain
    assert fingerprint(make(preset="paper", force_gain_states=True)) != plain


# ---------------------------------------------------------------- presets
def test_paper_preset_is_every_start_value():
    s = make(preset="paper")
    assert s.preset_changes == {}
    assert all(getattr(s, n) == v for n, v in START_VALUES.items() if n != "preset")
    assert fingerprint(s) == fingerprint(make(preset="paper", window=START_VALUES["window"]))


def test_auto_is_robust_in_a_host_that_sets_nothing():
    assert resolve_preset("auto") == "robust"
    auto, robust, paper = make(), make(preset="robust"), make(preset="paper")
    assert fingerprint(auto) == fingerprint(robust) != fingerprint(paper)
    for n, v in ROBUST_FIXED.items():
        assert getattr(auto, n) == v, n          # the variables read back what the estimator flies
    assert auto.core.fault_tolerance.enabled and auto.core.tuning.torque_gain_states


def test_a_value_set_overrides_its_preset_entry():
    s = make(window_gps_pos=7, nis_gross_factor=4.0, monitor_mag=False)
    assert (s.window_gps_pos, s.nis_gross_factor, s.monitor_mag) == (7, 4.0, False)
    assert s.core.fault_tolerance.gps_pos.window == 7 and not s.core.fault_tolerance.mag.enabled
    # set as a plain attribute (not through fmi2Set*), a start value cannot be told from one left
    # alone: it takes the preset's entry
    assert make(gyro_bias_states=False).gyro_bias_states


def _vr(s, name):
    return next(vr for vr, v in s.vars.items() if v.name == name)


def test_a_host_writing_a_start_value_keeps_it():
    s = FTCEKF(instance_name="est")
    s.set_boolean([_vr(s, "gyro_bias_states")], [False])       # fmi2SetBoolean before initialization
    s.set_integer([_vr(s, "window_gps_pos")], [START_VALUES["window_gps_pos"]])
    s.setup_experiment(start_time=0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert not s.gyro_bias_states and not s.core.tuning.gyro_bias_states
    assert s.core.fault_tolerance.gps_pos.window == START_VALUES["window_gps_pos"]
    assert s.mag_bias_states and s.core.tuning.mag_bias_states        # the rest: robust
    # a saved state flies on as it was (the explicit start value kept, the preset not re-applied)
    for _ in range(3):
        s.do_step(s.expected_time_s(), 0.01)
    t = FTCEKF(instance_name="est2")
    t._set_fmu_state(s._get_fmu_state())
    assert not t.core.tuning.gyro_bias_states and t.core.tuning.mag_bias_states
    # q_preset and Q1..Q4 go together: a user who picks a Q preset keeps all four of it
    s = make(q_preset="optimized")
    assert s.q_preset == "optimized" and "Q3" not in s.preset_changes
    assert PRESET_GROUPS[0][0] == "q_preset"


def test_robust_derives_the_gps_latency_and_the_wind_states():
    ch, notes = preset_values("robust", {"noise_profile": "realistic"})
    assert ch["latency_gps_steps"] == 10 and "wind_states" not in ch and notes
    ch, _ = preset_values("robust", {"noise_profile": "realistic", "latency_imu_steps": 1})
    assert ch["latency_gps_steps"] == 11          # a Jacobi host's period on top of the receiver's
    ch, notes = preset_values("robust", {"noise_profile": "paper", "process_rotor_drag_kd": 1e-4})
    assert "latency_gps_steps" not in ch and ch["wind_states"] and ch["gust_states"] and not notes
    s = make(noise_profile="realistic", process_rotor_drag_kd=1.19e-4)
    assert s.core.latency_gps_steps == 10 and s.core.core.tuning.wind_states


def test_unknown_preset_is_refused_with_its_name():
    with pytest.raises(SlaveError, match="preset = 'fast': must be one of auto, paper, robust"):
        make(preset="fast")


def test_a_0_1_0_state_loads_as_the_paper_preset():
    import numpy as np
    s = make(preset="paper")
    for _ in range(5):
        s.do_step(s.expected_time_s(), 0.01)
    state = s._get_fmu_state()
    del state["variables"]["preset"]                 # as 0.1.0 saved it
    t = FTCEKF(instance_name="est2")
    t._set_fmu_state(state)
    assert t.preset == "paper" and t.preset_changes == {}
    assert np.array_equal(t.core.x_hat, s.core.x_hat)


def test_schema_names_are_unique_and_ranges_hold_the_start():
    assert len(BY_NAME) == len(OPTIONS)
    for o in OPTIONS:
        if o.kind in ("real", "integer") and o.start != -1:
            assert o.min is None or o.start >= o.min, o.name
            assert o.max is None or o.start <= o.max, o.name
