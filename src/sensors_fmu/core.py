"""Sensor suite core: magnetometer, gyroscope and GPS with seeded noise and faults.

:class:`SensorSuite` turns the true state (12,) into the four sensor
3-vectors, one call per simulation step on an integer step counter
(t = step_index * dt_s).  Imports numpy and the project's cores only.

Random stream (fixed, whatever the noise profile, GPS rate or faults)
--------------------------------------------------------------------
* at construction: 3 standard normals, the stationary initial Gauss-Markov
  GPS position errors (drawn even when the profile is white);
* every step: 12 standard normals in one call, in the order
  mag xyz, gyro xyz, GPS position xyz, GPS velocity xyz (the GPS ones are
  used only on GPS sample steps), then 16 uniforms in one call (12 per-axis
  for ``garbage`` faults, 4 per-sensor for ``intermittent`` dropouts).

Pipeline per step: truth (eqs. (24)-(28)) + noise, then the fault specs in
list order (see :mod:`sensors_fmu.faults`).  GPS: sample at every step index
that is a multiple of ``gps_steps``, otherwise hold the last (possibly
faulty) sample with ``gps_new = False``.
"""
from __future__ import annotations

from dataclasses import asdict

import numpy as np

from sensors_fmu.faults import (N_UNIFORMS, SENSORS, FaultSpec, build_injectors, decode_float,
                                encode_float, parse_faults)
from sensors_fmu.models import (GYRO_MODELS, MAG_FIELD_EARTH_UT, NoiseProfile,
                                gauss_markov_coefficients, gps_steps_per_sample,
                                gyroscope_floats, magnetometer_floats, noise_profile)

_NAN = float("nan")
STATE_VERSION = 1


class SensorSuite:
    """Magnetometer, gyroscope and GPS of the quadrotor.

    Parameters
    ----------
    noise : str or NoiseProfile
        ``"paper"`` (default), ``"mems"`` or an explicit :class:`NoiseProfile`.
    gyro_model : {"body", "euler"}
        ``"body"``: body rates ``W(phi, theta) eta_dot`` (default);
        ``"euler"``: Euler-angle rates (paper eq. (26)).
    gps_rate_hz : float or None
        GPS sample rate [Hz]; None takes the profile's (paper 100, mems 10).
        ``1 / gps_rate_hz`` must be an integer multiple of ``dt_s``.
    dt_s : float
        Simulation step [s] (0.01 in the paper).
    faults : None, FaultSpec or sequence of FaultSpec
        Faults to inject (default: none; ``FaultSpec()`` is the paper's
        total gyro failure at 30 s).
    seed : int
        Seed (>= 0) of the suite's single ``numpy.random.Generator``.
    mag_field_earth_uT : array_like, shape (3,)
        Earth-frame magnetic field [uT].

    Attributes
    ----------
    mag : ndarray, shape (3,)
        Magnetometer output, body frame [uT] (read-only view, overwritten by
        each :meth:`measure`).
    gyro : ndarray, shape (3,)
        Gyroscope output [rad/s].
    gps_pos : ndarray, shape (3,)
        GPS position, earth frame [m] (held between GPS samples).
    gps_vel : ndarray, shape (3,)
        GPS velocity, earth frame [m/s] (held between GPS samples).
    outputs : ndarray, shape (12,)
        The four vectors above, concatenated (read-only view).
    gps_new : bool
        True when the last :meth:`measure` took a new GPS sample.

    Outputs are NaN before the first :meth:`measure`.  Reading them never
    changes the state.
    """

    def __init__(self, noise: str | NoiseProfile = "paper", *, gyro_model: str = "body",
                 gps_rate_hz: float | None = None, dt_s: float = 0.01, faults=None, seed: int = 1,
                 mag_field_earth_uT=MAG_FIELD_EARTH_UT) -> None:
        profile = noise if isinstance(noise, NoiseProfile) else noise_profile(noise)
        if gyro_model not in GYRO_MODELS:
            raise ValueError(f"gyro_model: {gyro_model!r} is not one of {GYRO_MODELS}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: must be an integer >= 0, got {seed!r}")
        rate = profile.gps_rate_hz if gps_rate_hz is None else gps_rate_hz
        self.gps_steps: int = gps_steps_per_sample(rate, dt_s)   # validates dt_s and the rate
        m_e = np.asarray(mag_field_earth_uT, dtype=float)
        if m_e.shape != (3,) or not np.all(np.isfinite(m_e)):
            raise ValueError(f"mag_field_earth_uT: must be 3 finite values [uT], got {mag_field_earth_uT!r}")

        self.profile = profile
        self.gyro_model = gyro_model
        self.gps_rate_hz = float(rate)
        self.dt_s = float(dt_s)
        self.seed = int(seed)
        self.faults: tuple[FaultSpec, ...] = parse_faults(faults)
        self._inj = build_injectors(self.faults, self.dt_s)
        self._m_e = tuple(float(v) for v in m_e)
        self._body = gyro_model == "body"
        self._s_mag = float(profile.sigma_mag_uT)
        self._s_gyro = float(profile.sigma_gyro_rad_s)
        self._s_vel = float(profile.sigma_gps_vel_m_s)
        period_s = self.gps_steps * self.dt_s
        sig_pos = (profile.sigma_gps_pos_xy_m, profile.sigma_gps_pos_xy_m, profile.sigma_gps_pos_z_m)
        coeffs = [gauss_markov_coefficients(s, profile.gps_pos_tau_s, period_s) for s in sig_pos]
        self._gm_a = tuple(a for a, _ in coeffs)
        self._gm_c = tuple(c for _, c in coeffs)

        self._rng = np.random.default_rng(self.seed)
        self._z = np.empty(12)
        self._u = np.empty(N_UNIFORMS)
        z0 = self._rng.standard_normal(3).tolist()
        # stationary start of the Gauss-Markov GPS position error
        self._gm = [float(s) * w for s, w in zip(sig_pos, z0)]
        self._gps_pos_held = [_NAN, _NAN, _NAN]
        self._gps_vel_held = [_NAN, _NAN, _NAN]
        self._out = np.full(12, _NAN)
        self.outputs = self._out.view()
        self.mag = self._out[0:3]
        self.gyro = self._out[3:6]
        self.gps_pos = self._out[6:9]
        self.gps_vel = self._out[9:12]
        for v in (self.outputs, self.mag, self.gyro, self.gps_pos, self.gps_vel):
            v.flags.writeable = False
        self.gps_new = False
        self._next_step = 0

    # ------------------------------------------------------------------ info
    @property
    def next_step(self) -> int:
        """Step index the next :meth:`measure` must be given."""
        return self._next_step

    @property
    def t_s(self) -> float:
        """Time of the last measurement [s] (NaN before the first)."""
        return (self._next_step - 1) * self.dt_s if self._next_step else _NAN

    # ------------------------------------------------------------------ step
    def measure(self, x_true, step_index: int) -> None:
        """Measure the true state at step ``step_index`` (t = step_index * dt_s).

        Parameters
        ----------
        x_true : array_like, shape (12,)
            [phi, theta, psi, phi_dot, theta_dot, psi_dot, x, y, z, x_dot,
            y_dot, z_dot] (rad, rad/s, m, m/s).
        step_index : int
            Must be 0 on the first call and increase by one per call (the
            noise and the Gauss-Markov state advance once per step).

        The results are written in place into :attr:`mag`, :attr:`gyro`,
        :attr:`gps_pos`, :attr:`gps_vel` and :attr:`gps_new`.
        """
        k = self._next_step
        if step_index != k:
            raise ValueError(f"step_index: expected {k} (consecutive steps from 0), got {step_index!r}")
        s = x_true.tolist() if type(x_true) is np.ndarray else list(map(float, x_true))
        if len(s) != 12:
            raise ValueError(f"x_true: expected 12 states, got {len(s)}")
        rng = self._rng
        rng.standard_normal(out=self._z)
        rng.random(out=self._u)
        z = self._z.tolist()
        u = self._u.tolist()
        phi, theta, psi, dphi, dtheta, dpsi, px, py, pz, vx, vy, vz = s
        f_mag, f_gyro, f_pos, f_vel = self._inj

        # eq. (24): m_B = R^T m_E + gamma_M
        m0, m1, m2 = magnetometer_floats(phi, theta, psi, *self._m_e)
        sg = self._s_mag
        n_mag = [sg * z[0], sg * z[1], sg * z[2]]
        mag = [m0 + n_mag[0], m1 + n_mag[1], m2 + n_mag[2]]
        for f in f_mag:
            f.apply(mag, n_mag, u, k)

        # eq. (26) / body rates: G = W eta_dot + gamma_G
        g0, g1, g2 = gyroscope_floats(phi, theta, dphi, dtheta, dpsi, self._body)
        sg = self._s_gyro
        n_gyro = [sg * z[3], sg * z[4], sg * z[5]]
        gyro = [g0 + n_gyro[0], g1 + n_gyro[1], g2 + n_gyro[2]]
        for f in f_gyro:
            f.apply(gyro, n_gyro, u, k)

        if k % self.gps_steps == 0:
            gm, a, c = self._gm, self._gm_a, self._gm_c
            # first-order Gauss-Markov position error, b <- a b + c w
            gm[0] = a[0] * gm[0] + c[0] * z[6]
            gm[1] = a[1] * gm[1] + c[1] * z[7]
            gm[2] = a[2] * gm[2] + c[2] * z[8]
            # eq. (27): Q = q + gamma_Q
            pos = [px + gm[0], py + gm[1], pz + gm[2]]
            n_pos = list(gm)
            for f in f_pos:
                f.apply(pos, n_pos, u, k)
            sg = self._s_vel
            n_vel = [sg * z[9], sg * z[10], sg * z[11]]
            # eq. (28): xi = q_dot + gamma_xi
            vel = [vx + n_vel[0], vy + n_vel[1], vz + n_vel[2]]
            for f in f_vel:
                f.apply(vel, n_vel, u, k)
            self._gps_pos_held = pos
            self._gps_vel_held = vel
            self.gps_new = True
            self._out[:] = mag + gyro + pos + vel
        else:
            self.gps_new = False
            self._out[0:6] = mag + gyro
        self._next_step = k + 1

    # ------------------------------------------------------------------ state
    def _config(self) -> dict:
        return {
            "dt_s": self.dt_s, "gps_steps": self.gps_steps, "gyro_model": self.gyro_model,
            "profile": asdict(self.profile), "mag_field_earth_uT": list(self._m_e),
            "faults": [asdict(f) for f in self.faults],
        }

    def get_state(self) -> dict:
        """Complete JSON-serialisable state (strict JSON: no NaN literals).

        Holds the Generator state, the step counter, the Gauss-Markov GPS
        errors, the held GPS sample, the current outputs and each fault's
        held value, plus the configuration (checked by :meth:`set_state`).
        """
        return {
            "version": STATE_VERSION,
            "config": self._config(),
            "seed": self.seed,
            "rng": self._rng.bit_generator.state,
            "next_step": self._next_step,
            "gm": [encode_float(v) for v in self._gm],
            "gps_pos_held": [encode_float(v) for v in self._gps_pos_held],
            "gps_vel_held": [encode_float(v) for v in self._gps_vel_held],
            "gps_new": bool(self.gps_new),
            "outputs": [encode_float(v) for v in self._out.tolist()],
            "faults": [[f.get_state() for f in inj] for inj in self._inj],
        }

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result on a suite built with the same configuration.

        Raises
        ------
        ValueError
            If the version or the configuration differ, or an entry is malformed.
        """
        try:
            if state["version"] != STATE_VERSION:
                raise ValueError(f"state version {state['version']!r}, expected {STATE_VERSION}")
            cfg = self._config()
            for key, value in cfg.items():
                if state["config"][key] != value:
                    raise ValueError(f"state config {key!r} = {state['config'][key]!r} differs from "
                                     f"this suite's {value!r}")
            gm = [decode_float(v) for v in state["gm"]]
            pos = [decode_float(v) for v in state["gps_pos_held"]]
            vel = [decode_float(v) for v in state["gps_vel_held"]]
            out = [decode_float(v) for v in state["outputs"]]
            if len(gm) != 3 or len(pos) != 3 or len(vel) != 3 or len(out) != 12:
                raise ValueError("state arrays have the wrong length")
            next_step = int(state["next_step"])
            if next_step < 0:
                raise ValueError(f"state next_step = {next_step}, must be >= 0")
            fstates = state["faults"]
            if len(fstates) != len(SENSORS) or any(len(a) != len(b) for a, b in zip(fstates, self._inj)):
                raise ValueError("state fault list does not match this suite's faults")
            probe = type(self._rng.bit_generator)(0)   # validate before touching self
            probe.state = state["rng"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed sensor state: {exc!r}") from exc
        self._rng.bit_generator.state = state["rng"]
        self.seed = int(state.get("seed", self.seed))
        self._gm = gm
        self._gps_pos_held = pos
        self._gps_vel_held = vel
        self._out[:] = out
        self.gps_new = bool(state["gps_new"])
        self._next_step = next_step
        for inj, fst in zip(self._inj, fstates):
            for f, st in zip(inj, fst):
                f.set_state(st)
