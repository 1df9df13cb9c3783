"""Measurement noise R1..R4 of the filters (eqs. (40), (43)): Table 5's, matched to a
sensor profile, or given (:func:`resolve_r`).

Units: R1 [uT^2] magnetometer, R2 [(rad/s)^2] gyroscope, R3 [m^2] GPS position,
R4 [(m/s)^2] GPS velocity, each Ri * I(3x3).
"""
from __future__ import annotations

from estimator_fmu.config_checks import ConfigError, _choice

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
