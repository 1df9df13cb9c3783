"""Typed, frozen configuration of the FTCEKF estimator (Table 5, section 4).

One source for every tuning number of the filters and the gyro fault detector;
the FMU's parameter start values come from here.

Units
-----
* Q (process noise, eq. (37)) is the *discrete* covariance added at every
  prediction step of Ts = 0.01 s, per block of the state X = [eta, omega, q, xi]
  (eq. (31)): Q1 [rad^2] angles, Q2 [(rad/s)^2] angle rates, Q3 [m^2] position,
  Q4 [(m/s)^2] velocity.  Table 5 gives each block as Qi * I(3x3).
* R (measurement noise, eqs. (40), (43)): R1 [uT^2] magnetometer, R2 [(rad/s)^2]
  gyroscope, R3 [m^2] GPS position, R4 [(m/s)^2] GPS velocity, each Ri * I(3x3).
* X0 [rad, rad/s, m, m/s] and P0 (a variance in the unit of each state, squared).

Readings of the paper (PAPER-NOTES.md)
--------------------------------------
* The printed X0 = [0, 0, -pi i/3, 0, ...] is garbled; it is read as an initial
  yaw *estimate* of -pi/3 rad (the truth starts at psi = 0): a yaw estimate
  error of -60 deg, with every other state estimate 0.  The filter should
  converge from it in < 3 s (section 4.1).
* P0 = 0.1 * I(12x12).

Every validation error is a :class:`ConfigError` (a ``ValueError``) whose
message names the field and the allowed range and whose ``field`` attribute
holds the field name, so the FMU adapter can name its own variable.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Table 5 process-noise presets (Q1, Q2, Q3, Q4): rad^2, (rad/s)^2, m^2, (m/s)^2 per step.
Q_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "not_optimized": (7.61e-11, 6.72e-7, 2.44e-8, 2.70e-10),
    "optimized": (9.39e-7, 1.00e-7, 2.78e-6, 8.36e-5),   # GWO-optimised (section 3.3)
}

#: Initial state estimate of section 4: yaw estimate -pi/3 rad, everything else 0.
X0_PAPER: tuple[float, ...] = (0.0, 0.0, -math.pi / 3.0) + (0.0,) * 9

#: Table 5 measurement noise (R1, R2, R3, R4): uT^2, (rad/s)^2, m^2, (m/s)^2.
TABLE5_R: tuple[float, float, float, float] = (0.3, 0.05, 0.1, 0.1)
R_NAMES: tuple[str, ...] = ("R1", "R2", "R3", "R4")
#: How R1..R4 are chosen (:func:`resolve_r`): "auto" = custom if any Ri is given, else
#: table5 for the "paper" sensor profile and matched for every other one.
R_PRESETS: tuple[str, ...] = ("auto", "table5", "matched", "custom")
#: Body-rate RMS [rad/s] that turns the gyro scale-factor error into a noise variance in
#: :func:`matched_r`: the order measured on the project's helices (paper-s2 over [3, 30] s:
#: 0.44 / 0.24 / 0.03 rad/s on the three axes, the SMC reacting to the sensor noise).
MATCHED_BODY_RATE_RMS_RAD_S = 0.5
#: Speed and acceleration RMS per axis [m/s, m/s^2] that turn the GPS latency into a noise
#: variance in :func:`matched_r` (the filter fuses a delayed reading as a current one): measured
#: on paper-s2 over [3, 60] s, per axis 1.34 / 1.33 / 1.00 m/s and 1.27 / 1.32 / 0.07 m/s^2.
MATCHED_SPEED_RMS_M_S = 1.25
MATCHED_ACCEL_RMS_M_S2 = 1.1

GYRO_MODELS = ("body", "euler")
DETECTOR_MODES = ("nis", "paper")
PAPER_W_SOURCES = ("measurement", "predicted")
SCENARIOS = ("cekf1", "ftcekf")


class ConfigError(ValueError):
    """Invalid configuration value; ``field`` names the offending field."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


def _finite(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise ConfigError(name, f"must be a real number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(name, f"must be finite, got {v!r}")
    return v


def _positive(name: str, v) -> float:
    v = _finite(name, v)
    if v <= 0.0:
        raise ConfigError(name, f"must be > 0, got {v!r}")
    return v


def _nonneg(name: str, v) -> float:
    v = _finite(name, v)
    if v < 0.0:
        raise ConfigError(name, f"must be >= 0, got {v!r}")
    return v


def _integer(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < lo:
        raise ConfigError(name, f"must be an integer >= {lo}, got {v!r}")
    return int(v)


def _choice(name: str, v, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise ConfigError(name, f"must be one of {', '.join(allowed)}; got {v!r}")
    return v


def _check_windowed_test(cfg) -> None:
    """Check and normalise the fields every windowed chi-square test shares (the gyro
    detector's and each sensor's): window, persistence, stuck_count, pfa_upper, pfa_lower."""
    object.__setattr__(cfg, "window", _integer("window", cfg.window, 1))
    object.__setattr__(cfg, "persistence", _integer("persistence", cfg.persistence, 1))
    sc = _integer("stuck_count", cfg.stuck_count, 0)
    if sc == 1:
        raise ConfigError("stuck_count", "must be 0 (disabled) or an integer >= 2, got 1")
    object.__setattr__(cfg, "stuck_count", sc)
    pu = _finite("pfa_upper", cfg.pfa_upper)
    if not 0.0 < pu < 0.5:
        raise ConfigError("pfa_upper", f"must be in (0, 0.5), got {pu!r}")
    pl = _finite("pfa_lower", cfg.pfa_lower)
    if not 0.0 <= pl < 0.5:
        raise ConfigError("pfa_lower", f"must be in [0, 0.5) (0 disables), got {pl!r}")
    object.__setattr__(cfg, "pfa_upper", pu)
    object.__setattr__(cfg, "pfa_lower", pl)
    for name in ("lsb", "noise_std", "calibration_s", "saturation"):   # None: from the sensor profile
        if getattr(cfg, name) is not None:
            object.__setattr__(cfg, name, _nonneg(name, getattr(cfg, name)))
    if not isinstance(cfg.calibration_spread, (bool, np.bool_)):
        raise ConfigError("calibration_spread", f"must be a bool, got {cfg.calibration_spread!r}")
    object.__setattr__(cfg, "calibration_spread", bool(cfg.calibration_spread))
    sp = _finite("stuck_pfa", cfg.stuck_pfa)
    if not 0.0 < sp < 0.5:
        raise ConfigError("stuck_pfa", f"must be in (0, 0.5), got {sp!r}")
    object.__setattr__(cfg, "stuck_pfa", sp)


#: NIS calibration [s] after arming for the sensor profiles other than "paper" (whose true
#: noise is Table 5's R: there the plain chi-square quantiles hold and the paper reproduces).
PROFILE_CALIBRATION_S = 20.0


def resolve_profile_tests(cfg, sensor: str, noise_profile: str):
    """``cfg`` (DetectorConfig or SensorTestConfig of ``sensor``) with its None fields
    (lsb, noise_std, calibration_s, saturation) taken from the sensor profile ``noise_profile``:
    the profile's quantization step and white noise std of that sensor (GPS: not
    quantized), its saturation (the gyro's range; none for the others), and
    :data:`PROFILE_CALIBRATION_S` for profiles other than "paper".
    An unknown profile name (a custom sensor) gives 0 everywhere."""
    from dataclasses import replace
    from sensors_fmu.models import NOISE_PROFILES
    p = NOISE_PROFILES.get(noise_profile)
    lsb, std, sat = 0.0, 0.0, 0.0
    if p is not None and sensor == "gyro":
        lsb, std, sat = p.gyro_lsb_rad_s, p.sigma_gyro_rad_s, p.gyro_range_rad_s
    elif p is not None and sensor == "mag":
        lsb, std = p.mag_lsb_uT, p.sigma_mag_uT
    cal = PROFILE_CALIBRATION_S if p is not None and noise_profile != "paper" else 0.0
    return replace(cfg, lsb=lsb if cfg.lsb is None else cfg.lsb,
                   noise_std=std if cfg.noise_std is None else cfg.noise_std,
                   calibration_s=cal if cfg.calibration_s is None else cfg.calibration_s,
                   saturation=sat if cfg.saturation is None else cfg.saturation)


def matched_r(profile, body_rate_rms_rad_s: float = MATCHED_BODY_RATE_RMS_RAD_S,
              gps_latency_fused_s: float = 0.0, gyro_bias_states: bool = False,
              mag_bias_states: bool = False, gyro_scale_states: bool = False) -> tuple[float, ...]:
    """R1..R4 matched to a sensor profile (``sensors_fmu.models.NoiseProfile``):
    the variance per axis of each reading's error about the model's prediction,
    as the filter sees it: without bias states a bias counts as noise; with
    ``gyro_bias_states`` the gyro's constant bias and bias instability are left out of R2
    (the filter estimates them), with ``mag_bias_states`` the hard-iron offset out of R1, with
    ``gyro_scale_states`` the scale-factor term out of R2.

    * R1 [uT^2] = sigma_mag^2 + LSB^2/12 + mean over the axes of the hard-iron offset^2;
    * R2 [(rad/s)^2] = sigma_gyro^2 + LSB^2/12 + mean of the constant bias^2 + B^2 (bias
      instability) + mean of the scale-factor error^2 x ``body_rate_rms_rad_s``^2;
    * R3 [m^2] = mean of the three position variances (stationary Gauss-Markov, or white)
      + (speed RMS x GPS latency)^2;
    * R4 [(m/s)^2] = sigma_vel^2 + (acceleration RMS x GPS latency)^2.

    The latency terms: the filter fuses a reading of t - latency as a reading of t, whose
    error is then the motion over the latency (:data:`MATCHED_SPEED_RMS_M_S`,
    :data:`MATCHED_ACCEL_RMS_M_S2`); ``gps_latency_fused_s`` [s] of it fused at its time of
    validity (estimator_fmu.delay) is taken out.  Left out: the rate random walk (K^2 t: 5e-11
    (rad/s)^2 after 200 s in the ``realistic`` profile, against 7.6e-7 of white noise).
    """
    def ms(v):
        return sum(float(x) ** 2 for x in v) / len(v)
    p = profile
    r1 = p.sigma_mag_uT ** 2 + p.mag_lsb_uT ** 2 / 12.0 + (0.0 if mag_bias_states else ms(p.mag_offset_uT))
    bias2 = 0.0 if gyro_bias_states else ms(p.gyro_bias_rad_s) + p.gyro_bias_instability_rad_s ** 2
    r2 = (p.sigma_gyro_rad_s ** 2 + p.gyro_lsb_rad_s ** 2 / 12.0 + bias2
          + (0.0 if gyro_scale_states else ms(p.gyro_scale_error) * body_rate_rms_rad_s ** 2))
    lat = max(0.0, p.gps_latency_s - gps_latency_fused_s)
    r3 = (2.0 * p.sigma_gps_pos_xy_m ** 2 + p.sigma_gps_pos_z_m ** 2) / 3.0 + (MATCHED_SPEED_RMS_M_S * lat) ** 2
    r4 = p.sigma_gps_vel_m_s ** 2 + (MATCHED_ACCEL_RMS_M_S2 * lat) ** 2
    return (r1, r2, r3, r4)


def resolve_r(r_preset: str, noise_profile: str, given: dict,
              gps_latency_fused_s: float = 0.0, gyro_bias_states: bool = False,
              mag_bias_states: bool = False, gyro_scale_states: bool = False) -> tuple[tuple[float, ...], str]:
    """The R1..R4 a filter flies, and the preset they come from ("table5", "matched", "custom").

    ``given``: the Ri the user set ({"R2": 1e-4, ...}); ``gps_latency_fused_s``: the GPS
    receiver's latency the filter fuses at its time of validity, ``*_bias_states``,
    ``gyro_scale_states``: the calibration states the filter carries (passed on to matched_r).  With "auto", any given Ri makes
    the preset "custom" (the others keep Table 5's values); without, "table5" for the
    ``"paper"`` noise profile and "matched" (:func:`matched_r`) for every other one.  An Ri
    given beside an explicit "table5" or "matched" is refused (ConfigError): it would be
    ignored without a word otherwise.
    """
    _choice("r_preset", r_preset, R_PRESETS)
    bad = sorted(set(given) - set(R_NAMES))
    if bad:
        raise ConfigError("r_preset", f"unknown measurement-noise name(s) {bad}: R1..R4")
    # a value equal to Table 5's counts as not given: FTCEKF.fmu cannot tell it from its
    # start value, and every path resolves R the way the FMU does (set r_preset = custom
    # and the Ri wanted: the ones not given keep Table 5's values)
    given = {k: v for k, v in given.items() if v != TABLE5_R[R_NAMES.index(k)]}
    preset = r_preset
    if preset == "auto":
        preset = "custom" if given else ("table5" if noise_profile == "paper" else "matched")
    elif given and preset != "custom":
        raise ConfigError("r_preset", f"{', '.join(f'{k} = {v!r}' for k, v in sorted(given.items()))} given, "
                                      f"but R1..R4 are used only with r_preset = custom or auto "
                                      f"(r_preset = {r_preset!r})")
    if preset == "table5":
        return TABLE5_R, preset
    if preset == "matched":
        from sensors_fmu.models import NOISE_PROFILES
        if noise_profile not in NOISE_PROFILES:
            raise ConfigError("noise_profile", f"r_preset = matched needs a named sensor profile "
                                               f"({', '.join(NOISE_PROFILES)}), got {noise_profile!r}; "
                                               "for other sensors set r_preset = custom and R1..R4")
        return matched_r(NOISE_PROFILES[noise_profile], gps_latency_fused_s=gps_latency_fused_s,
                         gyro_bias_states=gyro_bias_states, mag_bias_states=mag_bias_states,
                         gyro_scale_states=gyro_scale_states), preset
    return tuple(float(given.get(n, TABLE5_R[i])) for i, n in enumerate(R_NAMES)), preset


#: per-step process noise of the augmented blocks (FilterTuning fields), in StateLayout block order
AUGMENTED_Q: tuple[str, ...] = ("Q_gyro_bias", "Q_mag_bias", "Q_dist_torque", "Q_dist_force", "Q_drag",
                                "Q_wind", "Q_gyro_scale", "Q_torque_gain", "Q_gust", "Q_force_gain")
#: their initial variances
#: FilterTuning fields of the process model's airframe (plant_fmu.airframe)
PROCESS_AIRFRAME: tuple[str, ...] = ("process_rotor_drag_kd", "process_inflow_kz", "process_rotor_radius_m",
                                     "process_tau_motor_s", "process_rotor_k_eta")
AUGMENTED_P0: tuple[str, ...] = ("P0_gyro_bias", "P0_mag_bias", "P0_dist_torque", "P0_dist_force", "P0_drag",
                                 "P0_wind", "P0_gyro_scale", "P0_torque_gain", "P0_gust", "P0_force_gain")


@dataclass(frozen=True)
class FilterTuning:
    """Noise covariances, initial conditions and measurement model of both CEKFs.

    Parameters
    ----------
    Q1, Q2, Q3, Q4 : float
        Process noise per step (eq. (37)) on angles [rad^2], angle rates
        [(rad/s)^2], position [m^2], velocity [(m/s)^2]; >= 0.
        Default: Table 5 "not optimized".
    R1, R2, R3, R4 : float
        Measurement noise (eqs. (40), (43)): magnetometer [uT^2], gyroscope
        [(rad/s)^2], GPS position [m^2], GPS velocity [(m/s)^2]; > 0.
    X0 : tuple of 12 float
        Initial state estimate [rad, rad/s, m, m/s]; default :data:`X0_PAPER`.
        phi0, theta0 in (-pi/2, pi/2).
    P0 : float
        Initial covariance P0 = P0 * I(12x12) (variance in each state's unit^2); > 0.
    gyro_model : {"body", "euler"}
        "body": the gyro measures body rates omega_B = W(phi, theta) eta_dot
        (physical default); "euler": it measures eta_dot (paper eq. (26)).
    gyro_bias_states, mag_bias_states, disturbance_states : bool
        Augmented states (estimator_fmu.states; issue 14), all off in the paper's filter:
        the gyro bias b_g [rad/s] (a 15-state filter), the magnetometer's hard-iron offset
        b_m [uT], and unmodelled angular and linear accelerations d_eta [rad/s^2],
        d_xi [m/s^2].  Each is a random walk with the per-step variance ``Q_*`` and the
        initial variance ``P0_*`` below (initial estimate 0).
    Q_gyro_bias, P0_gyro_bias : float
        [(rad/s)^2] per step, and initially.  Defaults: a 1e-5 rad/s step (0.0014 rad/s
        over 200 s: the bias instability of a MEMS gyro) and a 3.2e-3 rad/s (0.18 deg/s)
        sigma, about the ``realistic`` profile's largest bias (0.2 deg/s).  A prior of
        0.57 deg/s lets the first second's transient from X0 (60 deg of yaw) into the
        rates and crashed helix flights flown on the estimate.
    Q_mag_bias, P0_mag_bias : float
        [uT^2] per step (a 1e-3 uT step), and initially (5 uT sigma: an uncalibrated
        airframe's hard-iron residual).
    Q_dist_torque, P0_dist_torque : float
        [(rad/s^2)^2] per step and initially (d_eta).
    Q_dist_force, P0_dist_force : float
        [(m/s^2)^2] per step and initially (d_xi; rotor drag at 2 m/s is about 1 m/s^2).
    drag_state : bool
        A horizontal drag state c_d [1/s] (estimator_fmu.states): xi_dot += -c_d (x_dot, y_dot, 0).
    Q_drag, P0_drag : float
        [(1/s)^2] per step (a 1e-3 1/s step) and initially (1 1/s sigma; the recommended
        airframe's rotor drag is about 0.45 1/s).
    process_rotor_drag_kd, process_inflow_kz, process_rotor_radius_m, process_tau_motor_s, process_rotor_k_eta : float
        The process model's airframe (plant_fmu.airframe.Airframe, the plant's coefficients
        of the same name): rotor drag [kg/rad], axial inflow [kg/rad], the rotor radius for
        translational lift [m], the motor lag time constant [s] (each 0 = off, the paper's
        model) and the rotor thrust coefficient that gives the rotor speeds [N.s^2/rad^2].
        With any of the first four on, the filters predict with the true plant's airframe
        code (in still air, or in the wind of the wind states) and its analytic Jacobian, and
        track the applied input through the
        lag from the commands; the drag state is then refused with rotor drag, inflow or
        lift (the same force twice).  :meth:`process_airframe` gives the Airframe.
    gyro_scale_states : bool
        Gyroscope scale-factor states k_g [1] (estimator_fmu.states): z_gyro = (1 + k_g) W eta_dot
        + b_g; held with the bias states before ``bias_learning_start_s``; matched R then
        leaves the scale-factor term out of R2.
    Q_gyro_scale, P0_gyro_scale : float
        [1] per step (a 1e-5 step: 1.4e-3 over 200 s, a slow temperature drift) and initially
        (a 3 % sigma: the MPU-6000's sensitivity tolerance).
    wind_states : bool
        Horizontal wind states (w_x, w_y) [m/s] (estimator_fmu.states), on which the process
        model's drag acts; only with rotor drag in it (``process_rotor_drag_kd`` > 0); held
        with the bias states before ``bias_learning_start_s``.
    Q_wind, P0_wind : float
        [(m/s)^2] per step (a 0.01 m/s step: 1.4 m/s over 200 s) and initially (2 m/s sigma).
    torque_gain_states : bool
        Torque-gain states k_tau [1] per axis (estimator_fmu.states): the fractional error of
        eq. (1)'s torque gains b1..b3, i.e. of the inertia (the true I is I / (1 + k_tau)).
        CEKF1 learns them from the gyro; CEKF2, which has none, takes CEKF1's estimate of
        ``torque_gain_lookback_s`` before the gyro is declared failed, and flies on it.  Held
        with the bias states before ``bias_learning_start_s``.
    Q_torque_gain, P0_torque_gain : float
        [1] per step (1e-10: 0.14 % over 200 s) and initially (3e-3: a 5.5 % sigma, about a
        uniform +-10 % spread of the inertia's, whose sigma is 5.8 %).  In the SMC's chattering the
        gyro's scale factor and the inertia's error are one factor to the filter (the rates the
        torques make, as the gyro reads them): with ``gyro_scale_states`` too, the scale factors
        take the inertia's error and k_tau stays near 0; without them, k_tau takes both,
        (1 + k_g) / (1 + inertia error) - 1 (tests/test_torque_gain.py).
    torque_gain_lookback_s : float
        [s] how long before the gyro's declaration CEKF1's torque gains are taken for CEKF2
        (default 0.5 s: before the faulty readings the detector needed have reached them).
    torque_gain_all_terms : bool
        k_tau scales every term of eq. (1) divided by an inertia: the rotor friction (a2 p^2,
        a5 q^2, a8 r^2) and the gyroscopic terms (a3, a6 Omega_bar) as well as b u (off: b u
        only, campaigns 77-79).  A uniform inertia error f scales all of them by 1 / f; with b u
        alone a friction and gyroscopic term 1 - 1 / f off is left, which a filter without the
        gyro (CEKF2) integrates into the attitude (campaign 82).
    gust_states : bool
        Gust states (g_x, g_y) [m/s] (estimator_fmu.states) on top of ``wind_states`` (needed):
        the drag sees the air velocity xi - (w + g); first-order Gauss-Markov gusts, where the
        wind is a random walk.
    Q_gust, P0_gust : float
        [(m/s)^2] per step and initially.  Defaults 1e-3 and 0.1: a steady-state sigma of
        sqrt(Q / (1 - exp(-2 Ts / tau))) = 0.32 m/s at Ts = 0.01 s, tau = 2 s (chosen on 77's
        first 16 draws, whose gusts have 0.5 m/s: 0.5 m/s itself gave a larger p95).
    gust_state_tau_s : float
        [s] the gusts' correlation time, > 0 (default 2 s).
    force_gain_states : bool
        A force-gain state k_F [1] in both filters (estimator_fmu.states): every translational
        force per unit mass of eqs. (2), (4) (thrust and drag) times 1 + k_F, so that the true
        mass is m / (1 + k_F).  The GPS sees it without the gyro (a mass error is a vertical
        acceleration), so CEKF2 learns it too.  Not with ``drag_state``.
    Q_force_gain, P0_force_gain : float
        [1] its random-walk variance per step (default 1e-10) and initial variance (3e-3: a
        sigma of 5.5 %, a +-10 % mass error uniform).
    bias_learning_start_s : float
        [s] the bias states (and the scale-factor, wind and torque-gain states) take no correction
        before this time (their Kalman gain rows are zero): while the attitude converges from X0
        (the paper's 60 deg yaw error) the innovations are its error, which a bias state would
        otherwise absorb, and a hard-iron offset is not separable from the heading until the
        vehicle moves.  The wind, through the drag, trades against the tilt: learning from
        t = 0 it took -3 m/s on a windless figure-8, and the gyro scale factors 3-6 % of error
        with it through the translational lift (campaign 69's gyro false alarm).
    Q2_cekf2 : float
        [(rad/s)^2] per step: CEKF2's process noise on the angle rates from ``Q2_cekf2_from_s``
        on (0, the default: Q2 throughout, the paper's).  CEKF2 has no gyro: the rates are
        the model's, and the rotation about the Earth's field, which the magnetometer cannot
        see, rests on them and on the GPS's slow view of the tilt.  Q2 lets the rates random-walk
        into that rotation; a smaller Q2_cekf2 keeps CEKF2 on the model (docs/campaigns.md:
        Q2 / 100 nearly halves the roll and yaw after a gyro failure on helices and figure-8s,
        campaign 75, and takes a third off them with model mismatch and wind, campaign 76).
    Q2_cekf2_from_s : float
        [s] CEKF2 flies Q2 until this time, while it converges from X0 (60 deg of yaw, which a
        small rate noise would take far longer to bring in), then Q2_cekf2.
    """

    Q1: float = Q_PRESETS["not_optimized"][0]
    Q2: float = Q_PRESETS["not_optimized"][1]
    Q3: float = Q_PRESETS["not_optimized"][2]
    Q4: float = Q_PRESETS["not_optimized"][3]
    R1: float = TABLE5_R[0]
    R2: float = TABLE5_R[1]
    R3: float = TABLE5_R[2]
    R4: float = TABLE5_R[3]
    X0: tuple = field(default=X0_PAPER)
    P0: float = 0.1
    gyro_model: str = "body"
    gyro_bias_states: bool = False
    mag_bias_states: bool = False
    disturbance_states: bool = False
    Q_gyro_bias: float = 1e-10
    P0_gyro_bias: float = 1e-5
    Q_mag_bias: float = 1e-6
    P0_mag_bias: float = 25.0
    Q_dist_torque: float = 1e-4
    P0_dist_torque: float = 1.0
    Q_dist_force: float = 1e-4
    P0_dist_force: float = 1.0
    drag_state: bool = False
    Q_drag: float = 1e-6
    P0_drag: float = 1.0
    gyro_scale_states: bool = False
    Q_gyro_scale: float = 1e-10
    P0_gyro_scale: float = 9e-4
    wind_states: bool = False
    Q_wind: float = 1e-4
    P0_wind: float = 4.0
    process_rotor_drag_kd: float = 0.0
    process_inflow_kz: float = 0.0
    process_rotor_radius_m: float = 0.0
    process_tau_motor_s: float = 0.0
    process_rotor_k_eta: float = 5.57e-6
    torque_gain_states: bool = False
    Q_torque_gain: float = 1e-10
    P0_torque_gain: float = 3e-3
    torque_gain_lookback_s: float = 0.5
    torque_gain_all_terms: bool = False
    gust_states: bool = False
    Q_gust: float = 1e-3
    P0_gust: float = 0.1
    gust_state_tau_s: float = 2.0
    force_gain_states: bool = False
    Q_force_gain: float = 1e-10
    P0_force_gain: float = 3e-3
    bias_learning_start_s: float = 5.0
    Q2_cekf2: float = 0.0
    Q2_cekf2_from_s: float = 3.0

    def __post_init__(self) -> None:
        for name in ("Q1", "Q2", "Q3", "Q4") + AUGMENTED_Q:
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        for name in ("bias_learning_start_s", "Q2_cekf2", "Q2_cekf2_from_s", "torque_gain_lookback_s"):
            object.__setattr__(self, name, _nonneg(name, getattr(self, name)))
        object.__setattr__(self, "gust_state_tau_s", _positive("gust_state_tau_s", self.gust_state_tau_s))
        for name in ("R1", "R2", "R3", "R4", "P0") + AUGMENTED_P0:
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        for name in ("gyro_bias_states", "mag_bias_states", "disturbance_states", "drag_state", "wind_states",
                     "gyro_scale_states", "torque_gain_states", "gust_states", "torque_gain_all_terms",
                     "force_gain_states"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(name, f"must be True or False, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        for name in PROCESS_AIRFRAME:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ConfigError(name, f"must be a real number, got {v!r}")
        try:
            af = self.process_airframe()
        except ValueError as e:
            # name the field the user set (process_<x>), not the Airframe's own (<x>)
            msg = str(e)
            for name in PROCESS_AIRFRAME:
                own = "Airframe." + name[len("process_"):] + " "
                if msg.startswith(own):
                    raise ConfigError(name, msg[len(own):]) from None
            raise ConfigError("process_airframe", msg) from None
        if (af.rotor_drag_kd > 0.0 or af.inflow_kz > 0.0 or af.rotor_radius_m > 0.0) and self.drag_state:
            raise ConfigError("drag_state", "the drag state and the process model's rotor drag "
                              "(process_rotor_drag_kd, process_inflow_kz, process_rotor_radius_m) model "
                              "the same force; switch one off")
        if self.wind_states and not af.rotor_drag_kd > 0.0:
            raise ConfigError("wind_states", "the wind states need rotor drag in the process model "
                              "(process_rotor_drag_kd > 0): without it the wind barely enters the model and "
                              "is not observable")
        if self.force_gain_states and self.drag_state:
            raise ConfigError("force_gain_states", "the force gain scales the process model's own drag, not the "
                              "drag state's (an acceleration of its own); switch one off")
        if self.gust_states and not self.wind_states:
            raise ConfigError("gust_states", "the gust states ride on the wind states (the drag sees w + g): "
                              "set wind_states = true")
        try:
            x0 = tuple(self.X0)
        except TypeError:
            raise ConfigError("X0", f"must be a sequence of 12 reals, got {self.X0!r}") from None
        if len(x0) != 12:
            raise ConfigError("X0", f"must have 12 entries, got {len(x0)}")
        x0 = tuple(_finite(f"X0[{i}]", v) for i, v in enumerate(x0))
        for i in (0, 1):
            if not -0.5 * math.pi < x0[i] < 0.5 * math.pi:
                raise ConfigError(f"X0[{i}]", f"must be in (-pi/2, pi/2) rad, got {x0[i]!r}")
        object.__setattr__(self, "X0", x0)
        _choice("gyro_model", self.gyro_model, GYRO_MODELS)

    @classmethod
    def preset(cls, name: str = "not_optimized", **overrides) -> "FilterTuning":
        """Tuning with the Table 5 Q preset ``name`` ("not_optimized" or "optimized")."""
        _choice("q_preset", name, tuple(Q_PRESETS))
        q1, q2, q3, q4 = Q_PRESETS[name]
        kw = dict(Q1=q1, Q2=q2, Q3=q3, Q4=q4)
        kw.update(overrides)
        return cls(**kw)

    def process_airframe(self):
        """The process model's :class:`plant_fmu.airframe.Airframe`."""
        from plant_fmu.airframe import Airframe
        return Airframe(rotor_drag_kd=float(self.process_rotor_drag_kd), inflow_kz=float(self.process_inflow_kz),
                        rotor_radius_m=float(self.process_rotor_radius_m),
                        tau_motor_s=float(self.process_tau_motor_s),
                        rotor_k_eta=float(self.process_rotor_k_eta))

    def layout(self):
        """The filters' :class:`~estimator_fmu.states.StateLayout`."""
        from estimator_fmu.states import StateLayout
        return StateLayout(self.gyro_bias_states, self.mag_bias_states, self.disturbance_states,
                           self.drag_state, self.wind_states, self.gyro_scale_states, self.torque_gain_states,
                           gust=self.gust_states, force_gain=self.force_gain_states)

    def _blocks(self, prefix: str) -> list[float]:
        """The augmented blocks' ``prefix`` value, once per state of the block."""
        from estimator_fmu.states import BLOCK_SIZES
        return [getattr(self, prefix + b) for b in self.layout().blocks() for _ in range(BLOCK_SIZES[b])]

    def q_diag_cekf2(self, switched: bool = True) -> np.ndarray:
        """CEKF2's Q diagonal: :meth:`q_diag` with, once ``switched`` (from ``Q2_cekf2_from_s``
        on), Q2_cekf2 on the angle rates (when > 0), and 0 on the torque-gain states, which
        CEKF2 does not estimate (:meth:`p0_cekf2`)."""
        q = self.q_diag()
        if switched and self.Q2_cekf2 > 0.0:
            q[3:6] = self.Q2_cekf2
        o = self.layout().offset("torque_gain")
        if o is not None:
            q[o:o + 3] = 0.0
        return q

    def p0_cekf2(self) -> np.ndarray:
        """CEKF2's initial covariance: :meth:`p0` with the torque-gain states' rows and columns 0.
        CEKF2 has no gyro, and the magnetometer and GPS see the inertia too weakly to learn it;
        carrying k_tau's variance (as consider states) it flew worse after a gyro failure than
        with k_tau as known (docs/campaigns.md, 77).  It flies k_tau as known: 0 until it takes
        CEKF1's at the gyro's declaration (:meth:`estimator_fmu.ftcekf.FTCEKF._hand_torque_gain`)."""
        p = self.p0()
        o = self.layout().offset("torque_gain")
        if o is not None:
            p[o:o + 3, :] = 0.0
            p[:, o:o + 3] = 0.0
        return p

    def q_diag(self) -> np.ndarray:
        """Diagonal of Q (eq. (37)), shape (n,), blocks [Q1, Q2, Q3, Q4] x 3, then the
        augmented blocks' Q_* (per state of each block)."""
        return np.array(np.repeat([self.Q1, self.Q2, self.Q3, self.Q4], 3).tolist() + self._blocks("Q_"),
                        dtype=float)

    def p0(self):
        """P0 of the filters: the scalar P0 (P0 * I) for the paper's 12 states; with
        augmented states the (n, n) diagonal [P0 x 12, P0_* per state of each block]."""
        extra = self._blocks("P0_")
        if not extra:
            return self.P0
        return np.diag([self.P0] * 12 + extra)

    def r_by_channel(self) -> dict[str, float]:
        """Measurement variance of each channel: mag, gyro, gps_pos, gps_vel."""
        return {"mag": self.R1, "gyro": self.R2, "gps_pos": self.R3, "gps_vel": self.R4}


@dataclass(frozen=True)
class DetectorConfig:
    """Gyroscope fault detector settings (section 3.2.2 and the NIS default).

    Parameters
    ----------
    mode : {"nis", "paper"}
        "nis" (default): two-sided windowed chi-square test of the normalized
        innovation squared of the gyro channels plus a stuck-output check.
        "paper": the printed likelihood of eqs. (45)-(48).
    window : int
        NIS window length N [samples]; the window sum is chi2(3N) under H0.
    pfa_upper : float
        False-alarm probability of the upper-tail test per evaluation, in (0, 0.5).
    pfa_lower : float
        False-alarm probability of the lower-tail ("variance collapse") test, in
        [0, 0.5); 0 disables it.  Meaningful only when R2 is the true gyro noise
        variance (a deliberately inflated R2 makes NIS small on a healthy gyro).
    stuck_count : int
        A gyro axis repeating a bit-identical reading ``stuck_count`` times in a
        row fails the test; 0 disables the check.  Must be >= 2 otherwise.
    persistence : int
        Consecutive failing tests needed to declare the fault (>= 1).
    arming_delay_s : float
        No test is evaluated before this time [s] (start-up convergence from X0).
    lsb : float or None
        Quantization step of the readings [the sensor's unit]; 0 = not quantized; None =
        the sensor profile's (:func:`resolve_profile_tests`).  With
        ``lsb`` > 0 the stuck check fails a run of identical codes only as long as a
        healthy sensor with ``noise_std`` reaches with probability ``stuck_pfa`` per
        sample (estimator_fmu.calibration): ``stuck_count`` is then a lower bound.
    noise_std : float or None
        White noise std of one reading [the sensor's unit] (the stuck check's noise-to-LSB
        ratio); None = the sensor profile's.
    stuck_pfa : float
        Per-sample false-alarm probability of the quantization-aware stuck check, in (0, 0.5).
    saturation : float or None
        Output range of the sensor [the sensor's unit]: a reading at or beyond +-saturation
        is the sensor's clip, and a run of them is no stuck output (a gyro past its
        range repeats the clip value bit for bit); 0 = no saturation; None = the sensor
        profile's (the gyro's range, :func:`resolve_profile_tests`).
    calibration_s : float
        NIS calibration [s]: the window thresholds are fitted to the NIS measured over
        this long after arming (estimator_fmu.calibration; the NIS tests arm at its end,
        the stuck and non-finite checks at arming); 0 = off (plain chi-square quantiles);
        None = :data:`PROFILE_CALIBRATION_S` for a sensor profile other than "paper", else 0.
    calibration_spread : bool
        With a calibration: also measure the spread of the sums of ``window`` successive
        NIS samples over it, and widen the window thresholds to it when it exceeds what the
        samples' lag-1 correlation predicts (estimator_fmu.calibration.NisCalibration).
        False: the lag-1 (AR(1)) model alone, as before.
    rho : float
        Penalty rho of eq. (46) (paper mode), > 0.
    mu : float
        Threshold mu of eq. (48) (paper mode), > 0.
    paper_w_source : {"measurement", "predicted"}
        What enters eq. (46) as w: the gyro reading ("measurement", the reading
        under which a likelihood rising on a fault makes sense) or the predicted
        gyro output h_gyro(X_bar) (the text's "predicted angular rate").
    """

    mode: str = "nis"
    window: int = 50
    # Defaults chosen on campaigns (docs/campaigns.md): at pfa 1e-6 the window-mean NIS
    # tails gave 4 false alarms in 1000 nominal 200 s helix flights, at 1e-7 and below 0;
    # stuck_count 3 with persistence 3 declares a zero or stuck gyro 0.03-0.04 s after
    # the onset (10 gave 0.10-0.11 s).
    pfa_upper: float = 1.0e-8
    pfa_lower: float = 1.0e-8
    stuck_count: int = 3
    persistence: int = 3
    lsb: float | None = None
    noise_std: float | None = None
    stuck_pfa: float = 1.0e-9
    calibration_s: float | None = None
    saturation: float | None = None
    calibration_spread: bool = False
    arming_delay_s: float = 5.0
    rho: float = 0.011
    mu: float = 3.08125
    paper_w_source: str = "measurement"

    def __post_init__(self) -> None:
        _choice("mode", self.mode, DETECTOR_MODES)
        _choice("paper_w_source", self.paper_w_source, PAPER_W_SOURCES)
        _check_windowed_test(self)
        ad = _finite("arming_delay_s", self.arming_delay_s)
        if ad < 0.0:
            raise ConfigError("arming_delay_s", f"must be >= 0 s, got {ad!r}")
        object.__setattr__(self, "arming_delay_s", ad)
        object.__setattr__(self, "rho", _positive("rho", self.rho))
        object.__setattr__(self, "mu", _positive("mu", self.mu))


#: Sensors the fault-tolerance layer monitors, in the order of measurement.CHANNELS.
MONITORED_SENSORS: tuple[str, ...] = ("mag", "gyro", "gps_pos", "gps_vel")


@dataclass(frozen=True)
class SensorTestConfig:
    """Fault test of one sensor on the active filter's innovation (fault-tolerance layer).

    The statistic is the normalized innovation squared of the sensor's 3-row block,
    NIS = nu_s^T S_s^-1 nu_s with nu_s, S_s taken *before* the update (chi2(3) on
    a healthy sensor and a consistent filter), summed over a sliding window of up
    to ``window`` samples; a window of c samples is tested against chi2(3c)
    quantiles, so the test runs from the first sample (after a restart too).

    Parameters
    ----------
    enabled : bool
        Monitor this sensor (declare, exclude, re-admit).  False: never declared.
    window : int
        Sliding window length N [samples of the sensor] (>= 1).
    pfa_upper : float
        Upper-tail false-alarm probability per test, in (0, 0.5).
    pfa_lower : float
        Lower-tail (variance collapse) false-alarm probability, [0, 0.5); 0 = off.
    stuck_count : int
        Bit-identical consecutive readings on an axis that fail the test; 0 = off, else >= 2.
    persistence : int
        Consecutive failing tests to declare the fault (>= 1).
    readmit_s : float
        A declared sensor is re-admitted after passing its test (run against the
        active filter, which does not use it) without a failure for this long [s];
        0 = never re-admit.
    lsb, noise_std, stuck_pfa, calibration_s, saturation, calibration_spread
        The real-sensor settings of the test, as in :class:`DetectorConfig` (the
        quantization-aware stuck check, the NIS calibration after arming, the clip that
        is no stuck output, the calibration of the window sums' spread).
    gross_factor : float
        A single reading whose NIS exceeds this many times the test's one-sample threshold
        (the chi-square quantile at ``pfa_upper``, calibrated once the NIS calibration has
        ended), or that is not finite, is declared at once, without waiting for
        ``persistence`` failing readings: a gross error.  The filters fuse each reading before the declaration, and a 5 Hz
        receiver's third reading is 0.4 s after its first; a whole receiver biased by 5 m
        and 5 m/s gave its velocity a NIS of 2600, and CEKF1's update on it raised the
        gyro's NIS past its threshold before the GPS velocity was declared.  0 = off
        (default); else > 1.
    """

    enabled: bool = True
    window: int = 50
    pfa_upper: float = 1.0e-8
    pfa_lower: float = 0.0
    stuck_count: int = 3
    persistence: int = 3
    readmit_s: float = 2.0
    lsb: float | None = None
    noise_std: float | None = None
    stuck_pfa: float = 1.0e-9
    calibration_s: float | None = None
    saturation: float | None = None
    calibration_spread: bool = False
    gross_factor: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, (bool, np.bool_)):
            raise ConfigError("enabled", f"must be a bool, got {self.enabled!r}")
        object.__setattr__(self, "enabled", bool(self.enabled))
        _check_windowed_test(self)
        object.__setattr__(self, "readmit_s", _nonneg("readmit_s", self.readmit_s))
        g = _finite("gross_factor", self.gross_factor)
        if g != 0.0 and not g > 1.0:
            raise ConfigError("gross_factor", f"must be 0 (off) or > 1, got {g!r}")
        object.__setattr__(self, "gross_factor", g)


@dataclass(frozen=True)
class FaultToleranceConfig:
    """Monitoring of every sensor, reconfiguration and recovery (docs/fault-tolerance.md).

    Parameters
    ----------
    enabled : bool
        Run the layer at all.  None (default) means: on in detector mode "nis",
        off in "paper" (the paper's gyro-only scheme as printed); resolved by
        :meth:`resolved`.
    gyro : bool
        Let the gyro detector (:class:`DetectorConfig`) declare and exclude the gyro;
        False: the detector does not run (the layer's other sensors still do).
    mag, gps_pos, gps_vel : SensorTestConfig
        Tests of the magnetometer, GPS position and GPS velocity.
    gyro_readmit_s : float
        Re-admission time of a declared gyro [s] (its declaration is the gyro
        detector's, :class:`DetectorConfig`); 0 = latched, as in the paper.
    history_s : float
        Length of the buffer of readings and filter states kept for rollback [s], > 0.
    snapshot_every : int
        Filter states are stored every this many steps (>= 1).
    dr_q3 : float
        Dead reckoning: extra process noise per step on the position while GPS
        position is excluded [m^2] (added to Q3; 1e-4 at Ts = 0.01 s is a velocity
        error density of 0.01 m^2/s).
    dr_q4 : float
        Extra process noise per step on the velocity while GPS position *and*
        velocity are excluded [(m/s)^2] (added to Q4; 1e-3 at Ts = 0.01 s is an
        acceleration error density of 0.1 m^2/s^3: sigma of the position ~30 m
        after 30 s).
    keep_last_attitude : bool
        Once the gyro is declared, a windowed (NIS) test does not exclude a magnetometer
        that still reads a field of the Earth's strength: it is the last attitude sensor
        (without it the heading is unobservable).  A dead one (zero, stuck, garbage) is
        excluded as before.  The price: a magnetometer with a soft fault after the gyro's
        loss stays in, and the GPS tests may then fire instead.  Off by default (issue 13's
        behaviour); the real-sensor campaigns switch it on, where the airframe's unmodelled
        forces make CEKF2's magnetometer test fire on a healthy sensor.
    handover_state : bool
        When the gyro is declared failed, CEKF2 restarts from CEKF1's stored state (x and P) at
        least ``FilterTuning.torque_gain_lookback_s`` old, from before the faulty readings the
        detector needed, and replays the stored magnetometer and GPS readings since then
        without the gyro.  CEKF2 runs without the gyro from the start (the paper's warm
        standby), and on a mismatched airframe its own attitude sits degrees off CEKF1's; it
        then starts where CEKF1 was.  The torque gains are flown as known, as with
        ``torque_gain_states`` alone.  It needs this layer's history (``enabled``); without
        it, or before the first snapshot that old, CEKF2 takes the torque gains alone.  Off by
        default (the paper's switch).
    track_torque_gain : bool
        Before any declaration of the gyro, CEKF2 takes CEKF1's torque gains
        (``FilterTuning.torque_gain_states``) from the newest snapshot at least
        ``torque_gain_lookback_s`` old at every snapshot, flown as known, as at the
        hand-over.  Without it CEKF2 flies the nominal inertia until the gyro fails, and on
        a vehicle whose inertia is off by 9 %, with the controller's chattering, its attitude
        sits 5-15 deg off and its magnetometer test (run on CEKF2) fires on a healthy sensor.
        A gyro fault reaches CEKF2 through the gains only after the look-back, by when the
        detector has declared a total failure.  Off by default.
    gyro_onset_lookback : bool
        The look-back snapshot (``handover_state``'s restart, ``track_torque_gain``'s gains) is
        also no newer than the last step at which the gyro detector's window mean of NIS was at
        or below its healthy mean (the calibrated per-sample mean, 3 uncalibrated; "nis" mode
        only; during the NIS calibration, which has not measured that mean yet, the plain
        look-back).  A soft fault that the window test declares seconds after its onset (a drift of
        0.02 rad/s^2: 4.5 s on the `realistic` gyro) has been fused by CEKF1 for all that time,
        and a restart from a snapshot ``torque_gain_lookback_s`` old starts CEKF2 from a
        contaminated state.  When no snapshot of the history (``history_s``) is that old, CEKF2
        keeps its own state (it never used the gyro) and takes CEKF1's current torque gains.
        Off by default.
    """

    enabled: bool | None = None
    gyro: bool = True
    mag: SensorTestConfig = SensorTestConfig()
    gps_pos: SensorTestConfig = SensorTestConfig()
    gps_vel: SensorTestConfig = SensorTestConfig()
    gyro_readmit_s: float = 2.0
    history_s: float = 2.0
    snapshot_every: int = 10
    dr_q3: float = 1.0e-4
    dr_q4: float = 1.0e-3
    keep_last_attitude: bool = False
    handover_state: bool = False
    track_torque_gain: bool = False
    gyro_onset_lookback: bool = False

    def __post_init__(self) -> None:
        for name in ("keep_last_attitude", "handover_state", "track_torque_gain", "gyro_onset_lookback"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(name, f"must be a bool, got {getattr(self, name)!r}")
            object.__setattr__(self, name, bool(getattr(self, name)))
        if self.enabled is not None and not isinstance(self.enabled, (bool, np.bool_)):
            raise ConfigError("enabled", f"must be a bool or None, got {self.enabled!r}")
        if not isinstance(self.gyro, (bool, np.bool_)):
            raise ConfigError("gyro", f"must be a bool, got {self.gyro!r}")
        object.__setattr__(self, "gyro", bool(self.gyro))
        for name in ("mag", "gps_pos", "gps_vel"):
            if not isinstance(getattr(self, name), SensorTestConfig):
                raise ConfigError(name, f"must be a SensorTestConfig, got {getattr(self, name)!r}")
        object.__setattr__(self, "gyro_readmit_s", _nonneg("gyro_readmit_s", self.gyro_readmit_s))
        object.__setattr__(self, "history_s", _positive("history_s", self.history_s))
        object.__setattr__(self, "snapshot_every", _integer("snapshot_every", self.snapshot_every, 1))
        object.__setattr__(self, "dr_q3", _nonneg("dr_q3", self.dr_q3))
        object.__setattr__(self, "dr_q4", _nonneg("dr_q4", self.dr_q4))

    def resolved(self, detector_mode: str) -> "FaultToleranceConfig":
        """This configuration with ``enabled`` decided for ``detector_mode``."""
        if self.enabled is not None:
            return self
        return FaultToleranceConfig(**{**self.__dict__, "enabled": detector_mode != "paper"})
