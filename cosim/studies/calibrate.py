"""Sensor calibration from a static segment of a sensor log (``ftcekf calibrate``).

The log has the format ``ftcekf estimate`` reads (:mod:`cosim.studies.estimate`,
docs/estimator-fmu.md).  Over the chosen static segment:

* gyroscope, per axis: the bias [rad/s] (the mean: the vehicle is at rest, the
  Earth's rotation, <= 7.3e-5 rad/s, is not removed), and from the overlapping
  Allan deviation (``allantools.oadev``) the noise density N [rad/s/sqrt(Hz)],
  the bias instability B [rad/s] and, when the +1/2 slope shows, the rate
  random walk K [rad/s/sqrt(s)] (IEEE Std 952-1997, Annex C):

  - N: the slope -1/2 region (local log-log slope within +-0.1 of -1/2, before
    the minimum), sigma(tau) = N / sqrt(tau) fitted with the slope held at -1/2
    (N = the line's value at tau = 1 s);
  - K: the longest slope +1/2 run (>= half a decade) after the minimum,
    sigma(tau) = K sqrt(tau / 3), 0 when there is none;
  - B: the flat bottom, B = sigma_flat / 0.664 (0.664 = sqrt(2 ln2 / pi)), where
    sigma_flat^2 is the mean of sigma^2(tau) - N^2 / tau - K^2 tau / 3, weighted
    by the number of clusters at each tau, over the taus past the white region
    where that rest is at least half of sigma^2(tau): the white-noise and
    random-walk parts still present there are taken out rather than read into
    B, and the short taus, which hold the most clusters, weigh the most.

* magnetometer, per axis: the same noise figures [uT, uT/sqrt(Hz)], the mean
  and the hard-iron offset = mean - R^T m_E for the attitude and field the
  segment was recorded at (default: level, facing magnetic north, the model's
  field :data:`sensors_fmu.models.MAG_FIELD_EARTH_UT`);
* both: the quantization step (LSB) when the readings take few distinct
  values (all differences of distinct values multiples of the smallest);
* GPS, over the rows with gps_new = 1: the rate, the position error std per
  axis about the mean and its Gauss-Markov correlation time (from the lag-1
  autocorrelation of the samples), the velocity std per axis.

:func:`write_calibration` writes a TOML file whose ``[parameters.Sensors]`` and
``[parameters.FTCEKF]`` tables are FMU parameters (``ftcekf run --params``,
``ftcekf estimate --params``; :mod:`cosim.flight.params_file`), next to the
figures per axis, and a PNG of the Allan deviation curves.

:func:`static_log` makes a static log with the sensor core of Sensors.fmu
(:class:`sensors_fmu.core.SensorSuite`, the vehicle at rest, level, at the origin).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.fmi.archive import atomic_write_bytes
from cosim.flight.results import CSV_FORMAT
from cosim.studies.estimate import LOG_NAMES, SensorLog, format_table
from plant_fmu.params import QuadrotorParams
from sensors_fmu.core import SensorSuite
from estimator_fmu.config import matched_r
from sensors_fmu.models import BIAS_INSTABILITY_FACTOR, MAG_FIELD_EARTH_UT, NoiseProfile, magnetometer

AXES = "xyz"
#: Slope tolerance of the -1/2 and +1/2 regions of the Allan deviation.
SLOPE_TOL = 0.1
#: Fewest samples per Allan cluster at the longest tau used (tau <= T / this).
MIN_CLUSTERS = 9
#: Fewest taus (at 10 per decade) of a slope +1/2 region for the rate random walk to be read.
MIN_RUN = 5


class CalibrationError(ValueError):
    """The log or segment cannot be calibrated (exit code 2)."""


# ------------------------------------------------------------------ static log
def static_log(duration_s: float = 1800.0, noise_profile="realistic", seed: int = 1,
               dt_s: float = 0.01, gps_outages=()) -> tuple[list[str], np.ndarray]:
    """A static sensor log: Sensors.fmu's core at rest (level, yaw 0, at the origin).

    Parameters
    ----------
    duration_s : float
        Length [s]; the log has ``round(duration_s / dt_s) + 1`` rows from t = 0.
    noise_profile : str or NoiseProfile
        The sensor profile (``"realistic"`` by default).
    seed : int
        The sensors' seed.
    dt_s : float
        Step [s].

    Returns
    -------
    columns, data
        :data:`cosim.studies.estimate.LOG_NAMES` and the rows; u1 is the hover
        thrust m g [N], u2..u4 are 0.
    """
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise CalibrationError(f"duration_s: must be > 0 s, got {duration_s!r}")
    n = int(round(duration_s / dt_s)) + 1
    suite = SensorSuite(noise_profile, dt_s=dt_s, seed=seed, gps_outages=gps_outages)
    x = np.zeros(12)
    data = np.empty((n, len(LOG_NAMES)))
    data[:, 0] = np.arange(n) * dt_s
    out = suite.outputs
    for k in range(n):
        suite.measure(x, k)
        data[k, 1:13] = out
        data[k, 13] = 1.0 if suite.gps_new else 0.0
    p = QuadrotorParams()
    data[:, 14] = p.m * p.g
    data[:, 15:18] = 0.0
    return list(LOG_NAMES), data


def write_static_log(path, **kwargs) -> Path:
    """:func:`static_log` written to ``path`` (results.csv precision, 10 digits)."""
    columns, data = static_log(**kwargs)
    p = Path(path)
    atomic_write_bytes(p, format_table(columns, data, fmt=CSV_FORMAT))
    return p


# ------------------------------------------------------------------ Allan deviation
def allan_deviation(x: np.ndarray, dt_s: float, per_decade: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of the rate samples ``x`` (one per ``dt_s`` [s]).

    Uses ``allantools.oadev`` (rate data, ``data_type="freq"``) at taus log-spaced
    ``per_decade`` per decade from ``dt_s`` to ``T / MIN_CLUSTERS``.

    Returns
    -------
    taus : ndarray [s]
    adev : ndarray, in the unit of ``x``
    """
    import allantools
    x = np.asarray(x, dtype=float)
    n = len(x)
    if n < 10 * MIN_CLUSTERS:
        raise CalibrationError(f"{n} samples: too few for an Allan deviation (need >= {10 * MIN_CLUSTERS})")
    m_max = n // MIN_CLUSTERS
    m = np.unique(np.round(np.logspace(0.0, math.log10(m_max), int(per_decade * math.log10(m_max)) + 1)))
    taus, adev, _, _ = allantools.oadev(x, rate=1.0 / dt_s, data_type="freq", taus=m * dt_s)
    keep = np.isfinite(adev) & (adev > 0)
    return np.asarray(taus)[keep], np.asarray(adev)[keep]


@dataclass
class AllanFit:
    """Noise figures of one axis read off its Allan deviation curve.

    Attributes
    ----------
    noise_density : float
        N, unit/sqrt(Hz) (e.g. rad/s/sqrt(Hz)): the slope -1/2 line at tau = 1 s.
    bias_instability : float
        B, unit (e.g. rad/s): flat level / 0.664; NaN if no flat region.
    rate_random_walk : float
        K, unit/sqrt(s): the slope +1/2 line at tau = 3 s; 0 if the slope +1/2
        region does not show in the segment.
    tau_min_s : float
        tau of the curve's minimum [s].
    white_taus_s, flat_taus_s, rw_taus_s : tuple of (lo, hi)
        The tau ranges each figure was read from [s] ((nan, nan) when none).
    """

    noise_density: float
    bias_instability: float
    rate_random_walk: float
    tau_min_s: float
    white_taus_s: tuple
    flat_taus_s: tuple
    rw_taus_s: tuple
    bias_instability_min: float
    taus_s: np.ndarray = field(repr=False, default=None)
    adev: np.ndarray = field(repr=False, default=None)


def _range(t: np.ndarray) -> tuple:
    return (float(t[0]), float(t[-1])) if t.size else (math.nan, math.nan)


def fit_allan(taus: np.ndarray, adev: np.ndarray, n_samples: int) -> AllanFit:
    """Read N, B and K off an Allan deviation curve (see the module docstring).

    ``n_samples`` is the length of the series the curve was computed from (the
    weights of the fit are the numbers of clusters, n_samples / m, at each tau).

    Raises
    ------
    CalibrationError
        If no slope -1/2 region shows at the short taus (no white noise to read).
    """
    taus = np.asarray(taus, dtype=float)
    adev = np.asarray(adev, dtype=float)
    lt, la = np.log(taus), np.log(adev)
    slope = np.gradient(la, lt)
    if not abs(slope[0] + 0.5) <= SLOPE_TOL:
        raise CalibrationError(f"the Allan deviation starts with slope {slope[0]:.2f}, not -1/2 "
                               "(no white noise at the shortest tau); is the segment static?")
    i_min = int(np.argmin(adev))
    clusters = n_samples * taus[0] / taus            # weight of each tau: its number of clusters
    # N: slope -1/2 region, the contiguous run from the shortest tau, slope held at -1/2
    off = np.flatnonzero(np.abs(slope + 0.5) > SLOPE_TOL)
    white = np.arange(len(taus)) < (int(off[0]) if off.size else len(taus))
    n_d = float(np.exp(np.average(la[white] + 0.5 * lt[white], weights=clusters[white])))
    # K: slope +1/2 region, the longest contiguous run (>= MIN_RUN taus) after the minimum
    on = (np.abs(slope - 0.5) <= SLOPE_TOL) & (np.arange(len(taus)) > i_min)
    rw = np.zeros(len(taus), dtype=bool)
    best, start = 0, None
    for i in range(len(taus) + 1):
        if i < len(taus) and on[i]:
            start = i if start is None else start
        elif start is not None:
            if i - start > best:
                best, rw = i - start, (np.arange(len(taus)) >= start) & (np.arange(len(taus)) < i)
            start = None
    if best < MIN_RUN:
        rw[:] = False
    k_rw = float(np.exp(np.mean(la[rw] - 0.5 * lt[rw])) * math.sqrt(3.0)) if rw.any() else 0.0
    # B: the flat bottom, where what is left after the white noise and the random walk is at
    # least half the Allan variance; level = cluster-weighted mean of that rest
    rest = adev ** 2 - n_d ** 2 / taus - k_rw ** 2 * taus / 3.0
    flat = ~white & (rest >= 0.5 * adev ** 2)
    if flat.any():
        b = math.sqrt(float(np.average(rest[flat], weights=clusters[flat]))) / BIAS_INSTABILITY_FACTOR
    else:
        b = math.nan
    return AllanFit(n_d, b, k_rw, float(taus[i_min]), _range(taus[white]), _range(taus[flat]),
                    _range(taus[rw]), float(adev[i_min]) / BIAS_INSTABILITY_FACTOR, taus, adev)


def quantization_step(x: np.ndarray, max_levels_ratio: float = 0.2) -> float:
    """The LSB of quantized readings, 0 if they do not look quantized.

    Quantized: the distinct values are fewer than ``max_levels_ratio`` times the
    samples, and every difference between neighbouring distinct values is a whole
    multiple (within 1e-3 LSB, plus 1e-9 relative for the log's 10 digits) of the
    smallest one, which is then the LSB.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    u = np.unique(x)
    if len(u) < 2 or len(u) > max_levels_ratio * len(x):
        return 0.0
    d = np.diff(u)
    q = float(np.min(d))
    tol = 1e-3 * q + 1e-9 * float(np.max(np.abs(u)))
    r = d / q
    if np.all(np.abs(r - np.round(r)) * q <= tol):
        return q
    return 0.0


# ------------------------------------------------------------------ calibration
@dataclass
class Calibration:
    """Everything :func:`calibrate` found, per sensor and axis (SI units)."""

    source: str
    t_start_s: float
    t_end_s: float
    step_s: float
    n_samples: int
    gyro: list                 # 3 AllanFit
    gyro_bias_rad_s: list
    gyro_lsb_rad_s: float
    mag: list                  # 3 AllanFit
    mag_mean_uT: list
    mag_offset_uT: list
    mag_lsb_uT: float
    attitude_rad: tuple
    gps: dict

    def sensors_parameters(self) -> dict:
        """Sensors.fmu parameters (noise_profile = "custom") matching the segment."""
        h = self.step_s
        mean = lambda v: float(np.mean(v))  # noqa: E731
        g_n = mean([f.noise_density for f in self.gyro])
        m_n = mean([f.noise_density for f in self.mag])
        b = [f.bias_instability for f in self.gyro]
        p = {"noise_profile": "custom",
             "sigma_gyro_rad_s": g_n / math.sqrt(h),
             "sigma_mag_uT": m_n / math.sqrt(h)}
        for i, a in enumerate(AXES):
            p[f"gyro_bias_{a}_rad_s"] = float(self.gyro_bias_rad_s[i])
        p["gyro_bias_instability_rad_s"] = mean(b) if all(map(math.isfinite, b)) else 0.0
        p["gyro_bias_rw_rad_s_sqrt_s"] = mean([f.rate_random_walk for f in self.gyro])
        p["gyro_lsb_rad_s"] = float(self.gyro_lsb_rad_s)
        for i, a in enumerate(AXES):
            p[f"mag_offset_{a}_uT"] = float(self.mag_offset_uT[i])
        p["mag_lsb_uT"] = float(self.mag_lsb_uT)
        g = self.gps
        if g:
            p["sigma_gps_pos_xy_m"] = math.sqrt(0.5 * (g["pos_std_m"][0] ** 2 + g["pos_std_m"][1] ** 2))
            p["sigma_gps_pos_z_m"] = float(g["pos_std_m"][2])
            p["sigma_gps_vel_m_s"] = math.sqrt(mean(np.square(g["vel_std_m_s"])))
            p["gps_pos_tau_s"] = float(g["pos_tau_s"])
            p["gps_rate_hz"] = float(g["rate_hz"])
        return p

    def profile(self) -> NoiseProfile:
        """The calibrated figures as a sensor profile (what a static log cannot show, the
        scale factor, range, latency and outages, are 0; without GPS readings, so is GPS)."""
        s = self.sensors_parameters()
        return NoiseProfile(
            sigma_mag_uT=s["sigma_mag_uT"], sigma_gyro_rad_s=s["sigma_gyro_rad_s"],
            sigma_gps_pos_xy_m=s.get("sigma_gps_pos_xy_m", 0.0), sigma_gps_pos_z_m=s.get("sigma_gps_pos_z_m", 0.0),
            sigma_gps_vel_m_s=s.get("sigma_gps_vel_m_s", 0.0), gps_pos_tau_s=s.get("gps_pos_tau_s", 0.0),
            gyro_bias_rad_s=tuple(s[f"gyro_bias_{a}_rad_s"] for a in AXES),
            gyro_bias_rw_rad_s_sqrt_s=s["gyro_bias_rw_rad_s_sqrt_s"],
            gyro_bias_instability_rad_s=s["gyro_bias_instability_rad_s"], gyro_lsb_rad_s=s["gyro_lsb_rad_s"],
            mag_offset_uT=tuple(s[f"mag_offset_{a}_uT"] for a in AXES), mag_lsb_uT=s["mag_lsb_uT"])

    def estimator_parameters(self, preset: str = "robust") -> dict:
        """The FTCEKF.fmu values that complete ``preset`` for these sensors: measurement noise
        ``r_preset = "custom"`` with R1..R4 = :func:`estimator_fmu.config.matched_r` of
        :meth:`profile` (the same rule as ``r_preset = "matched"`` on a named profile: white
        noise, quantization, and the biases the filter counts as noise: all of them for the
        paper preset's 12 states, none that the robust preset's gyro and magnetometer bias states
        estimate; no scale-factor term, a static log has no rate), and the quantization step and
        white noise of the stuck checks.  R3, R4 only with GPS readings in the log."""
        from estimator_fmu.presets import ROBUST_FIXED, resolve_preset
        robust = resolve_preset(preset) == "robust"
        r = matched_r(self.profile(), gyro_bias_states=robust and ROBUST_FIXED["gyro_bias_states"],
                      mag_bias_states=robust and ROBUST_FIXED["mag_bias_states"])
        p = {"r_preset": "custom", "R1": r[0], "R2": r[1]}
        if self.gps:
            p["R3"], p["R4"] = r[2], r[3]
        s = self.sensors_parameters()
        p.update(lsb_gyro_rad_s=s["gyro_lsb_rad_s"], noise_std_gyro_rad_s=s["sigma_gyro_rad_s"],
                 lsb_mag_uT=s["mag_lsb_uT"], noise_std_mag_uT=s["sigma_mag_uT"])
        return p


def _segment(log: SensorLog, t_start_s, t_end_s) -> np.ndarray:
    t = log.time_s
    a = t[0] if t_start_s is None else float(t_start_s)
    b = t[-1] if t_end_s is None else float(t_end_s)
    if not (math.isfinite(a) and math.isfinite(b) and a < b):
        raise CalibrationError(f"segment [{a!r}, {b!r}] s: start must be before end")
    sel = (t >= a - 1e-9) & (t <= b + 1e-9)
    if sel.sum() < 10 * MIN_CLUSTERS:
        raise CalibrationError(f"{log.source}: segment [{a:g}, {b:g}] s holds {int(sel.sum())} rows; "
                               f"the log spans [{t[0]:g}, {t[-1]:g}] s")
    return sel


def _axis_fit(x: np.ndarray, h: float, name: str, where: str) -> AllanFit:
    if not np.all(np.isfinite(x)):
        raise CalibrationError(f"{where}: column {name} has missing or non-finite readings in the segment")
    taus, adev = allan_deviation(x - np.mean(x), h)
    try:
        return fit_allan(taus, adev, len(x))
    except CalibrationError as exc:
        raise CalibrationError(f"{where}: column {name}: {exc}") from None


def _gps(log: SensorLog, sel: np.ndarray) -> dict:
    new = sel & (log.values["gps_new"] != 0.0)
    idx = np.flatnonzero(new)
    if idx.size < 10:
        return {}
    t = log.time_s[idx]
    h = log.step_s
    period = max(1, round(float(np.median(np.diff(t))) / h)) * h    # a whole number of steps
    pos = np.column_stack([log.values[c][idx] for c in ("gps_x", "gps_y", "gps_z")])
    vel = np.column_stack([log.values[c][idx] for c in ("gps_vx", "gps_vy", "gps_vz")])
    pos_std = pos.std(axis=0, ddof=1)
    # Gauss-Markov correlation time from the lag-1 autocorrelation over regular samples
    dev = pos - pos.mean(axis=0)
    regular = np.abs(np.diff(t) - period) <= 1e-6 * period
    taus = []
    for j in range(3):
        num = float(np.sum(dev[:-1, j][regular] * dev[1:, j][regular]))
        rho = num / float(np.sum(dev[:, j] ** 2)) if np.any(dev[:, j]) else 0.0
        taus.append(-period / math.log(rho) if 0.0 < rho < 1.0 and rho > 0.05 else 0.0)
    expected = int(round((t[-1] - t[0]) / period)) + 1
    return {"rate_hz": 1.0 / period, "n_samples": int(idx.size), "missing_samples": max(0, expected - idx.size),
            "pos_mean_m": pos.mean(axis=0).tolist(), "pos_std_m": pos_std.tolist(),
            "pos_tau_s": float(np.mean(taus)), "pos_tau_axes_s": taus,
            "vel_std_m_s": vel.std(axis=0, ddof=1).tolist()}


def calibrate(log: SensorLog, t_start_s=None, t_end_s=None, attitude_rad=(0.0, 0.0, 0.0),
              mag_field_earth_uT=MAG_FIELD_EARTH_UT) -> Calibration:
    """Calibrate the sensors over the static segment [t_start_s, t_end_s] of ``log``.

    Parameters
    ----------
    log : SensorLog
        From :func:`cosim.studies.estimate.read_sensor_log`.
    t_start_s, t_end_s : float or None
        The static segment [s] (default: the whole log).
    attitude_rad : (phi, theta, psi)
        Attitude the segment was recorded at [rad] (for the hard-iron offset).
    mag_field_earth_uT : array_like (3,)
        Earth-frame field there [uT].
    """
    sel = _segment(log, t_start_s, t_end_s)
    h = log.step_s
    where = log.source
    gyro = [_axis_fit(log.values[f"gyro_{a}"][sel], h, f"gyro_{a}", where) for a in AXES]
    mag = [_axis_fit(log.values[f"mag_{a}"][sel], h, f"mag_{a}", where) for a in AXES]
    g_bias = [float(np.mean(log.values[f"gyro_{a}"][sel])) for a in AXES]
    m_mean = [float(np.mean(log.values[f"mag_{a}"][sel])) for a in AXES]
    m_true = magnetometer(*attitude_rad, np.asarray(mag_field_earth_uT, dtype=float))
    g_lsb = min(quantization_step(log.values[f"gyro_{a}"][sel]) for a in AXES)
    m_lsb = min(quantization_step(log.values[f"mag_{a}"][sel]) for a in AXES)
    t = log.time_s[sel]
    return Calibration(where, float(t[0]), float(t[-1]), h, int(sel.sum()), gyro, g_bias, g_lsb,
                       mag, m_mean, (np.asarray(m_mean) - m_true).tolist(), m_lsb,
                       tuple(float(v) for v in attitude_rad), _gps(log, sel))


# ------------------------------------------------------------------ output
def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    v = float(v)
    return "nan" if math.isnan(v) else repr(v)


def _table(name: str, items: dict, comments: dict | None = None) -> list[str]:
    lines = [f"[{name}]"]
    for k, v in items.items():
        c = (comments or {}).get(k)
        lines.append(f"{k} = {_toml_value(v)}" + (f"    # {c}" if c else ""))
    return lines + [""]


def calibration_toml(cal: Calibration, preset: str = "robust") -> str:
    """The TOML text :func:`write_calibration` writes."""
    g, m = cal.gyro, cal.mag
    lines = ["# Written by `ftcekf calibrate` (cosim/studies/calibrate.py); docs/sensors.md.",
             "# [parameters.*]: FMU parameters, read by `ftcekf run --params` and `ftcekf estimate --params`.",
             "# [gyro], [mag], [gps]: the figures per axis (x, y, z), SI units, for reference.", ""]
    lines += _table("meta", {"source": cal.source, "t_start_s": cal.t_start_s, "t_end_s": cal.t_end_s,
                             "step_s": cal.step_s, "n_samples": cal.n_samples,
                             "attitude_rad": list(cal.attitude_rad), "estimator_preset": preset})
    lines += _table("gyro", {
        "noise_density_rad_s_sqrt_hz": [f.noise_density for f in g],
        "bias_instability_rad_s": [f.bias_instability for f in g],
        "rate_random_walk_rad_s_sqrt_s": [f.rate_random_walk for f in g],
        "bias_rad_s": cal.gyro_bias_rad_s,
        "lsb_rad_s": cal.gyro_lsb_rad_s,
        "tau_min_s": [f.tau_min_s for f in g],
        "white_taus_s": [list(f.white_taus_s) for f in g],
        "flat_taus_s": [list(f.flat_taus_s) for f in g],
    }, {"rate_random_walk_rad_s_sqrt_s": "0 = no slope +1/2 region in the segment",
        "lsb_rad_s": "0 = the readings do not look quantized"})
    lines += _table("mag", {
        "noise_density_uT_sqrt_hz": [f.noise_density for f in m],
        "bias_instability_uT": [f.bias_instability for f in m],
        "mean_uT": cal.mag_mean_uT,
        "offset_uT": cal.mag_offset_uT,
        "lsb_uT": cal.mag_lsb_uT,
    }, {"offset_uT": "hard-iron offset: mean - R^T m_E at meta.attitude_rad"})
    if cal.gps:
        lines += _table("gps", {k: v for k, v in cal.gps.items()})
    lines += _table("parameters.Sensors", cal.sensors_parameters())
    lines += _table("parameters.FTCEKF", cal.estimator_parameters(preset),
                    {"R1": "uT^2", "R2": "(rad/s)^2", "R3": "m^2", "R4": "(m/s)^2"})
    return "\n".join(lines)


def plot_allan(cal: Calibration, path) -> Path:
    """PNG of the Allan deviation curves of the gyro [deg/s] and magnetometer [uT]
    axes, with the fitted -1/2 lines and flat levels."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    deg = 180.0 / math.pi
    for ax, fits, scale, unit, title in ((axs[0], cal.gyro, deg, "deg/s", "gyroscope"),
                                         (axs[1], cal.mag, 1.0, "uT", "magnetometer")):
        for a, f, col in zip(AXES, fits, ("C0", "C1", "C2")):
            ax.loglog(f.taus_s, f.adev * scale, color=col, label=f"{a}")
            ax.loglog(f.taus_s, f.noise_density / np.sqrt(f.taus_s) * scale, ":", color=col, lw=0.8)
            if math.isfinite(f.bias_instability):
                ax.axhline(BIAS_INSTABILITY_FACTOR * f.bias_instability * scale, ls="--", color=col, lw=0.8)
        n = np.mean([f.noise_density for f in fits]) * scale
        bs = [f.bias_instability for f in fits if math.isfinite(f.bias_instability)]
        b = f"{np.mean(bs) * scale:.3g} {unit}" if bs else "no flat region"
        ax.set_title(f"{title}: N = {n:.3g} {unit}/sqrt(Hz), B = {b}", fontsize=10)
        ax.set_xlabel("averaging time tau [s]")
        ax.set_ylabel(f"Allan deviation [{unit}]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(title="axis (dotted: slope -1/2 fit, dashed: 0.664 B)", fontsize=8)
    fig.suptitle(f"{Path(cal.source).name}: [{cal.t_start_s:g}, {cal.t_end_s:g}] s")
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def write_calibration(cal: Calibration, out_toml, preset: str = "robust") -> tuple[Path, Path]:
    """Write the TOML file (its [parameters.FTCEKF] completing ``preset``) and the Allan
    figure next to it (same name, .png)."""
    p = Path(out_toml)
    atomic_write_bytes(p, calibration_toml(cal, preset).encode("utf-8"))
    png = plot_allan(cal, p.with_suffix(".png"))
    return p, png
