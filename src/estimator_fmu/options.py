"""The estimator's option schema: every parameter of FTCEKF.fmu declared once.

Each :class:`Option` is one FMU parameter: its name (the FMU variable's name, which is also
the scenario key under ``[parameters.FTCEKF]``, the campaign key where one exists and the
``--set`` name of ``ftcekf estimate``), type, unit, range, start value, one-line description
and what it depends on.  :data:`OPTIONS` lists them in the order FTCEKF.fmu registers them
(value references follow that order; a new option is appended at the end).  The FMU adapter
(estimator_fmu.slave) registers its parameters from this table in a loop, and the variable
table of docs/estimator-fmu.md is generated from it (:func:`options_markdown`).

The named presets over these start values (``paper``, ``robust``) are estimator_fmu.presets.

This module imports neither pythonfmu nor fmpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional

from estimator_fmu.config import (MONITORED_SENSORS, PROCESS_AIRFRAME, PROFILE_CALIBRATION_S, X0_PAPER, DetectorConfig, FaultToleranceConfig, FilterTuning,
                                  SensorTestConfig)
from estimator_fmu.delay import MAX_LATENCY_STEPS
from plant_fmu.airframe import AIRFRAME_DESCRIPTIONS, AIRFRAME_UNITS
from plant_fmu.params import STATE_DESCRIPTIONS, STATE_NAMES, STATE_UNITS, TABLE4
from sensors_fmu.models import NOISE_PROFILES

#: upper bound on the detector window [samples] (its buffer is allocated at initialization)
MAX_WINDOW = 100_000
#: upper bound on history_s [s] (its buffers are allocated at the first step)
MAX_HISTORY_S = 60.0

_TUNING = FilterTuning()
_DETECTOR = DetectorConfig()
_FT = FaultToleranceConfig()
_ST = SensorTestConfig()

#: sensor -> (unit of its reading, words) for the fault-tolerance variables
SENSOR_WORDS = {"mag": ("uT", "magnetometer"), "gyro": ("rad/s", "gyroscope"),
                "gps_pos": ("m", "GPS position"), "gps_vel": ("m/s", "GPS velocity")}
_SENSOR_WORDS = SENSOR_WORDS

#: FMU parameters of the augmented states: (switch, words, [(Q name, P0 name, unit, words, kind of noise)])
AUG_PARAMS = (
    ("gyro_bias_states", "gyro bias states b_g (a 15-state filter with the 12 of the paper)",
     (("Q_gyro_bias", "P0_gyro_bias", "rad2/s2", "gyro bias", "random-walk"),)),
    ("gyro_scale_states", "gyroscope scale-factor states k_g, z_gyro = (1 + k_g) W eta_dot + b_g",
     (("Q_gyro_scale", "P0_gyro_scale", "1", "gyro scale factor", "random-walk"),)),
    ("mag_bias_states", "magnetometer hard-iron offset states b_m",
     (("Q_mag_bias", "P0_mag_bias", "uT2", "magnetometer offset", "random-walk"),)),
    ("disturbance_states", "disturbance states: unmodelled angular (d_eta) and linear (d_xi) accelerations",
     (("Q_dist_torque", "P0_dist_torque", "rad2/s4", "angular-acceleration disturbance", "random-walk"),
      ("Q_dist_force", "P0_dist_force", "m2/s4", "acceleration disturbance", "random-walk"))),
    ("drag_state", "a horizontal drag state c_d, xi_dot += -c_d (x_dot, y_dot, 0) (rotor drag)",
     (("Q_drag", "P0_drag", "1/s2", "drag", "random-walk"),)),
    ("wind_states", "horizontal wind states (w_x, w_y), on which the drag acts (needs process_rotor_drag_kd > 0)",
     (("Q_wind", "P0_wind", "m2/s2", "wind", "random-walk"),)),
    ("torque_gain_states", "torque-gain states k_tau, eta_ddot += k_tau (b1 u2, b2 u3, b3 u4) (the inertia's "
     "error, learned with the gyro; CEKF2 takes CEKF1's when the gyro is declared failed; "
     "torque_gain_all_terms: on every inverse-inertia term of eq. (1))",
     (("Q_torque_gain", "P0_torque_gain", "1", "torque gain", "random-walk"),)),
    ("gust_states", "first-order Gauss-Markov gust states (g_x, g_y), g_{k+1} = exp(-Ts / gust_state_tau_s) g_k "
     "+ w_k, on top of the wind states (the drag sees w + g; needs wind_states)",
     (("Q_gust", "P0_gust", "m2/s2", "gust", "Gauss-Markov driving-noise"),)),
    ("force_gain_states", "a force-gain state k_F: every translational force per unit mass of eqs. (2), (4) "
     "(thrust and drag) times 1 + k_F, the mass's error (both filters learn it from the GPS; not with drag_state)",
     (("Q_force_gain", "P0_force_gain", "1", "force gain", "random-walk"),)),
)
_AUG_PARAMS = AUG_PARAMS

#: per-sensor test parameters of mag, gps_pos, gps_vel: (suffix, type, unit, description)
SENSOR_PARAMS = (
    ("window", "integer", None, "NIS sliding window [samples of the sensor], >= 1"),
    ("pfa_upper", "real", "1", "NIS upper-tail false-alarm probability per test, in (0, 0.5)"),
    ("pfa_lower", "real", "1", "NIS lower-tail (variance collapse) false-alarm probability, [0, 0.5), 0 = off"),
    ("stuck_count", "integer", None, "bit-identical consecutive readings on an axis that fail the test; "
                                     "0 = off, else >= 2"),
    ("persistence", "integer", None, "consecutive failing tests to declare the fault, >= 1"),
    ("readmit_s", "real", "s", "re-admission after passing the test this long without a failure [s]; 0 = never"),
)
_SENSOR_PARAMS = SENSOR_PARAMS

#: the values of the String parameter ``preset``
PRESET_NAMES = ("auto", "paper", "robust")


@dataclass(frozen=True)
class Option:
    """One estimator option = one FTCEKF.fmu parameter.

    ``kind`` is the FMI type ("real", "integer", "boolean", "string"); ``unit`` an FMI unit
    (None: dimensionless or not a number); ``start`` the FMU start value (the ``paper`` preset);
    ``min`` / ``max`` the declared range (None: unbounded); ``depends`` says when the option
    acts ("" = always)."""

    name: str
    kind: str
    start: Any
    description: str
    unit: Optional[str] = None
    min: Optional[float] = None
    max: Optional[float] = None
    depends: str = ""

    def fmi_kwargs(self) -> dict:
        """Keyword arguments of fmi_support.slave_base.ProjectSlave.<kind>(name, "parameter", ...)."""
        kw: dict[str, Any] = {"description": self.description, "start": self.start}
        if self.kind == "real":
            kw.update(unit=self.unit, min=self.min, max=self.max)
        elif self.kind == "integer":
            kw.update(min=self.min, max=self.max)
        return kw

    def python_type(self) -> type:
        return {"real": float, "integer": int, "boolean": bool, "string": str}[self.kind]


_DECLARED: list[Option] = []


def _add(kind: str, name: str, *, start, description: str, unit=None, min=None, max=None) -> None:
    if kind == "real":
        start = float(start)
    elif kind == "integer":
        start = int(start)
    elif kind == "boolean":
        start = bool(start)
    else:
        start = str(start)
    _DECLARED.append(Option(name, kind, start, description, unit, min, max))


def _real(name, **kw):
    _add("real", name, **kw)


def _integer(name, **kw):
    _add("integer", name, **kw)


def _boolean(name, **kw):
    _add("boolean", name, **kw)


def _string(name, **kw):
    _add("string", name, **kw)


def _declare_all() -> None:
    """Every parameter, in FTCEKF.fmu's registration order (value references follow it)."""
    _string("mode", start="ftcekf",
                description="scenario: cekf1 (CEKF1 only, no switching) or ftcekf (switch to CEKF2)")
    _string("q_preset", start="not_optimized",
                description="process noise: not_optimized or optimized (Table 5), or custom (Q1..Q4)")
    for name, unit, desc in (("Q1", "rad2", "angles"), ("Q2", "rad2/s2", "angle rates"),
                             ("Q3", "m2", "position"), ("Q4", "m2/s2", "velocity")):
        _real(name, unit=unit, min=0.0, start=getattr(_TUNING, name),
                  description=f"process noise variance per step on the {desc} "
                              f"(used when q_preset = custom)")
    _string("r_preset", start="auto",
                description="measurement noise: table5 (R of Table 5), matched (from the sensor profile "
                            "noise_profile), custom (R1..R4), or auto: custom if any of R1..R4 is set, "
                            "else table5 for noise_profile = paper and matched for the others")
    _string("noise_profile", start="paper",
                description=f"sensor profile that r_preset = matched reads: {', '.join(NOISE_PROFILES)} "
                            "(Sensors.fmu's profiles, docs/sensors.md)")
    for name, unit, desc in (("R1", "uT2", "magnetometer"), ("R2", "rad2/s2", "gyroscope"),
                             ("R3", "m2", "GPS position"), ("R4", "m2/s2", "GPS velocity")):
        _real(name, unit=unit, min=0.0, start=getattr(_TUNING, name),
                  description=f"{desc} measurement noise variance per axis (used when r_preset = "
                              f"custom, or auto with an Ri set; start: Table 5), > 0")
    _real("P0", min=0.0, start=_TUNING.P0,
              description="initial covariance P0 * I(12) (variance in each state's unit squared), > 0")
    _real("bias_learning_start_s", unit="s", min=0.0, start=_TUNING.bias_learning_start_s,
              description="the bias, scale-factor, wind and torque-gain states (gyro_bias_states, "
                          "mag_bias_states, gyro_scale_states, wind_states, torque_gain_states) take no "
                          "correction before this time [s]: the "
                          "attitude converges from X0 first")
    _real("Q2_cekf2", unit="rad2/s2", min=0.0, start=_TUNING.Q2_cekf2,
              description="CEKF2's process noise variance per step on the angle rates from Q2_cekf2_from_s "
                          "on (0: Q2 throughout, the paper's); CEKF2 has no gyro, and a smaller value keeps "
                          "its rates, and the heading about the Earth's field, on the model")
    _real("Q2_cekf2_from_s", unit="s", min=0.0, start=_TUNING.Q2_cekf2_from_s,
              description="CEKF2 flies Q2 until this time [s], while it converges from X0, then Q2_cekf2")
    _real("torque_gain_lookback_s", unit="s", min=0.0, start=_TUNING.torque_gain_lookback_s,
              description="CEKF2 takes CEKF1's torque-gain states (torque_gain_states) from this long before "
                          "the gyro's declaration [s], before the faulty readings reached them")
    _boolean("torque_gain_all_terms", start=False,
                 description="the torque-gain states scale every term of eq. (1) divided by an inertia "
                             "(rotor friction a2 p^2, a5 q^2, a8 r^2 and gyroscopic a3, a6 terms as well as "
                             "b u), not only the torques b u")
    _real("gust_state_tau_s", unit="s", min=0.0, start=_TUNING.gust_state_tau_s,
              description="correlation time of the gust states (gust_states) [s], > 0")
    for name in PROCESS_AIRFRAME:
        base = name[len("process_"):]
        _real(name, unit=AIRFRAME_UNITS[base], min=0.0, start=getattr(_TUNING, name),
                  description=f"the filters' process model (the plant's airframe code, in still air or in "
                              f"the wind of wind_states): {AIRFRAME_DESCRIPTIONS[base]}")
    for switch, words, blocks in _AUG_PARAMS:
        _boolean(switch, start=False,
                     description=f"augment both filters with {words} (estimator_fmu.states); off in the paper")
        for qn, pn, unit, what, kind in blocks:
            _real(qn, unit=unit, min=0.0, start=getattr(_TUNING, qn),
                      description=f"{what}: {kind} variance per filter period, >= 0 (with {switch})")
            _real(pn, unit=unit, min=0.0, start=getattr(_TUNING, pn),
                      description=f"{what}: initial variance (initial estimate 0), > 0 (with {switch})")
    for i, (name, unit, desc) in enumerate(zip(STATE_NAMES, STATE_UNITS, STATE_DESCRIPTIONS)):
        lim = 0.5 * math.pi if i < 2 else None
        _real(name + "0_hat", unit=unit, start=X0_PAPER[i],
                  min=-lim if lim else None, max=lim,
                  description=f"initial estimate X0 of the {desc} (paper: psi -pi/3, others 0)")
    _string("gyro_model", start=_TUNING.gyro_model,
                description="gyro measurement model: body (omega_B = W eta_dot) or euler (eq. 26)")
    _string("detector_mode", start=_DETECTOR.mode,
                description="gyro fault detector: nis (chi-square NIS + stuck check) or paper (eqs. 45-48)")
    _real("pfa_upper", unit="1", min=0.0, max=0.5, start=_DETECTOR.pfa_upper,
              description="NIS upper-tail false-alarm probability per test, in (0, 0.5)")
    _real("pfa_lower", unit="1", min=0.0, max=0.5, start=_DETECTOR.pfa_lower,
              description="NIS lower-tail (variance collapse) false-alarm probability, [0, 0.5), 0 = off")
    _integer("window", min=1, max=MAX_WINDOW, start=_DETECTOR.window,
                 description=f"NIS sliding window length [samples], 1..{MAX_WINDOW}")
    _integer("persistence", min=1, start=_DETECTOR.persistence,
                 description="consecutive failing tests to declare the fault, >= 1")
    _real("arming_delay_s", unit="s", min=0.0, start=_DETECTOR.arming_delay_s,
              description="no detector test before this time after the start, >= 0")
    _integer("stuck_count", min=0, start=_DETECTOR.stuck_count,
                 description="bit-identical consecutive gyro readings that fail the test; 0 = off, else >= 2")
    # real sensors (estimator_fmu.calibration): quantization-aware stuck check, NIS calibration
    for name, unit, what in (("lsb_gyro_rad_s", "rad/s", "gyro quantization step"),
                             ("noise_std_gyro_rad_s", "rad/s", "gyro white noise std per sample"),
                             ("lsb_mag_uT", "uT", "magnetometer quantization step"),
                             ("noise_std_mag_uT", "uT", "magnetometer white noise std per sample")):
        _real(name, unit=unit, min=-1.0, start=-1.0,
                  description=f"{what} for the quantization-aware stuck check; 0 = not quantized "
                              "(lsb), -1 = the noise_profile's figure (paper: not quantized)")
    _real("saturation_gyro_rad_s", unit="rad/s", min=-1.0, start=-1.0,
              description="the gyro's range: a reading at or beyond it is clipped, not a rate (the filters "
                          "do not fuse that axis; the stuck check knows the clip value); 0 = none, "
                          "-1 = the noise_profile's figure (paper: none)")
    _real("stuck_pfa", unit="1", min=0.0, max=0.5, start=_DETECTOR.stuck_pfa,
              description="per-sample false-alarm probability of the stuck check of a quantized sensor, "
                          "in (0, 0.5): it sets the run of identical codes that fails the test")
    _real("nis_calibration_s", unit="s", min=-1.0, start=-1.0,
              description="NIS tests calibrated over this long after arming_delay_s (their thresholds "
                          "fitted to the measured NIS mean, spread and correlation); 0 = off (plain "
                          "chi-square); -1 = auto: 0 for noise_profile = paper, "
                          f"{PROFILE_CALIBRATION_S:g} s for the other profiles")
    _real("nis_gross_factor", unit="1", min=0.0, start=0.0,
              description="a magnetometer or GPS reading whose NIS exceeds this many times its test's "
                          "one-sample threshold, or that is not finite, is declared at once, without the "
                          "persistence (a gross error the filters would otherwise fuse for persistence "
                          "readings); 0 = off, else > 1")
    _boolean("nis_calibration_spread", start=False,
                 description="with a NIS calibration: also fit the thresholds to the measured spread of "
                             "the window sums (bursts the lag-1 correlation misses); false = the lag-1 "
                             "model alone")
    _real("rho", unit="1", min=0.0, start=_DETECTOR.rho,
              description="penalty rho of eq. 46 (paper mode), > 0")
    _real("mu", unit="1", min=0.0, start=_DETECTOR.mu,
              description="threshold mu of eq. 48 (paper mode), > 0")
    _string("paper_w_source", start=_DETECTOR.paper_w_source,
                description="w in eq. 46 (paper mode): measurement (gyro reading) or predicted (h_gyro(X_bar))")
    _string("fault_tolerance", start="auto",
                description="every-sensor monitoring, exclusion and recovery: auto (on in detector_mode nis, "
                            "off in paper: the paper's gyro-only scheme), on, off")
    for sn in MONITORED_SENSORS:
        _boolean(f"monitor_{sn}", start=True,
                     description=f"monitor the {_SENSOR_WORDS[sn][1]} (declare, exclude, re-admit)"
                                 + (" with the gyro detector above" if sn == "gyro" else ""))
    _real("readmit_gyro_s", unit="s", min=0.0, start=_FT.gyro_readmit_s,
              description="a declared gyro is re-admitted after passing its test against CEKF2 this long "
                          "[s]; 0 = latched (the paper)")
    for sn in ("mag", "gps_pos", "gps_vel"):
        words = _SENSOR_WORDS[sn][1]
        for suffix, kind, unit, desc in _SENSOR_PARAMS:
            name = f"{suffix}_{sn}" if suffix != "readmit_s" else f"readmit_{sn}_s"
            start = getattr(_ST, suffix)
            if suffix == "window":
                _integer(name, min=1, max=MAX_WINDOW, start=start,
                             description=f"{words} test: {desc[:-6]}, 1..{MAX_WINDOW}")
            elif kind == "integer":
                _integer(name, min=0, start=start, description=f"{words} test: {desc}")
            else:
                _real(name, unit=unit, min=0.0, start=start, description=f"{words} test: {desc}")
    for name, what in (("latency_imu_steps", "magnetometer and gyroscope readings"),
                       ("latency_gps_steps", "GPS readings")):
        _integer(name, min=0, max=MAX_LATENCY_STEPS, start=0,
                     description=f"latency of the {what} [filter periods]: a reading arriving at t was valid "
                                 "at t - latency x step_size_s and is fused at that time, the filter running "
                                 "on a horizon delayed by the larger latency and its estimate propagated to "
                                 "t on the model (estimator_fmu.delay); 0 and 0 = undelayed fusion. A host "
                                 "that steps every FMU at once (Jacobi) delivers readings one period late: 1")
    _boolean("output_correction", start=False,
                 description="with latency_gps_steps > latency_imu_steps: the magnetometer and gyro readings "
                             "ahead of the delayed horizon also correct the output as it is propagated to t "
                             "(the active filter's last gain without GPS, fixed), while the gyro is used (not "
                             "after its declaration); false = the output is the horizon estimate propagated on "
                             "the model")
    _boolean("keep_last_attitude", start=_FT.keep_last_attitude,
                 description="once the gyro is declared, a windowed test does not exclude a magnetometer "
                             "that still reads an Earth-strength field (the last attitude sensor); a dead "
                             "one is excluded as before")
    _boolean("handover_state", start=_FT.handover_state,
                 description="when the gyro is declared failed, CEKF2 restarts from CEKF1's stored state "
                             "from before the faulty readings (torque_gain_lookback_s old) and replays the "
                             "magnetometer and GPS readings since then; off: the paper's switch to the "
                             "warm CEKF2")
    _boolean("track_torque_gain", start=_FT.track_torque_gain,
                 description="before any declaration of the gyro, CEKF2 takes CEKF1's torque gains "
                             "(torque_gain_states) from a snapshot torque_gain_lookback_s old at every "
                             "snapshot, flown as known; off: CEKF2 flies the nominal inertia until the "
                             "hand-over")
    _boolean("gyro_onset_lookback", start=_FT.gyro_onset_lookback,
                 description="the look-back snapshot of handover_state and track_torque_gain is also no "
                             "newer than the last step at which the gyro's window mean of NIS was at its "
                             "healthy mean (a soft gyro fault declared seconds after its onset); none that "
                             "old in the history: CEKF2 keeps its own state; off: torque_gain_lookback_s alone")
    _real("history_s", unit="s", min=0.0, max=MAX_HISTORY_S, start=_FT.history_s,
              description=f"readings and filter states kept for rollback and replay on an exclusion [s], "
                          f"in (0, {MAX_HISTORY_S:g}]")
    _real("dr_q3", unit="m2", min=0.0, start=_FT.dr_q3,
              description="dead reckoning: position process noise variance per step added to Q3 while GPS "
                          "position is excluded")
    _real("dr_q4", unit="m2/s2", min=0.0, start=_FT.dr_q4,
              description="dead reckoning: velocity process noise variance per step added to Q4 while GPS "
                          "position and velocity are excluded")
    _real("step_size_s", unit="s", min=0.0, start=0.01,
              description="filter period Ts; the communication step must be an integer multiple of it")
    _real("m", unit="kg", min=0.0, start=TABLE4.m,
              description="mass in the filter's process model (Table 4; change for mismatch studies)")
    _real("Ix", unit="kg.m2", min=0.0, start=TABLE4.Ix,
              description="inertia about body x in the filter's model")
    _real("Iy", unit="kg.m2", min=0.0, start=TABLE4.Iy,
              description="inertia about body y in the filter's model")
    _real("Iz", unit="kg.m2", min=0.0, start=TABLE4.Iz,
              description="inertia about body z in the filter's model")
    _real("drag", unit="1", min=0.0, start=1.0,
              description="factor on all Table 4 friction/drag coefficients (Kfa*, Kfd*) in the "
                          "filter's model; 1 = Table 4")
    # ---------------------------------------------------- appended after 0.1.0 (issue 30)
    _string("preset", start="auto",
            description="named setting of every option left at its start value: paper (the paper's scheme, "
                        "every start value), robust (every sensor monitored with real-sensor tests, bias, "
                        "torque-gain, force-gain, wind and gust states, delayed GPS fusion: what the "
                        "campaigns found), auto = robust (a host that sets nothing has its own vehicle and "
                        "sensors; the project's paper scenarios set paper). A parameter the host writes before "
                        "initialization, or whose value differs from its start value, keeps its value "
                        "(docs/estimator-fmu.md)")


_declare_all()


def _depends() -> dict[str, str]:
    """When each option acts, for the options that do not always act."""
    d = {n: "q_preset = custom" for n in ("Q1", "Q2", "Q3", "Q4")}
    d.update({n: "r_preset = custom, or auto with an Ri set" for n in ("R1", "R2", "R3", "R4")})
    d.update({n: "detector_mode = paper" for n in ("rho", "mu", "paper_w_source")})
    for switch, _words, blocks in AUG_PARAMS:
        for qn, pn, *_ in blocks:
            d[qn] = d[pn] = switch
    d.update(wind_states="process_rotor_drag_kd > 0", gust_states="wind_states",
             gust_state_tau_s="gust_states", Q2_cekf2_from_s="Q2_cekf2 > 0",
             torque_gain_all_terms="torque_gain_states", torque_gain_lookback_s="torque_gain_states",
             output_correction="latency_gps_steps > latency_imu_steps",
             nis_calibration_spread="nis_calibration_s > 0",
             gyro_onset_lookback="handover_state or track_torque_gain")
    ft = "fault_tolerance on (auto: detector_mode = nis)"
    for o in _DECLARED:
        if (o.name.startswith(("monitor_", "readmit_", "dr_q")) or o.name in (
                "history_s", "snapshot_every", "keep_last_attitude", "handover_state", "track_torque_gain",
                "nis_gross_factor")
                or any(o.name == f"{suffix}_{sn}" for suffix, *_ in SENSOR_PARAMS for sn in ("mag", "gps_pos", "gps_vel"))):
            d.setdefault(o.name, ft)
    return d


_DEPENDS = _depends()
OPTIONS: tuple[Option, ...] = tuple(
    Option(o.name, o.kind, o.start, o.description, o.unit, o.min, o.max, _DEPENDS.get(o.name, ""))
    for o in _DECLARED)
BY_NAME: dict[str, Option] = {o.name: o for o in OPTIONS}
#: the start value of every option: the ``paper`` preset
START_VALUES: dict[str, Any] = {o.name: o.start for o in OPTIONS}
OPTIONS_ORDER: tuple[str, ...] = tuple(o.name for o in OPTIONS)
