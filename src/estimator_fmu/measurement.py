"""Measurement models h(X) and their analytic Jacobians for both CEKF modes.

Sensor models (section 3.1, corrected readings of PAPER-NOTES.md):

* magnetometer, eq. (24):  m_B = R(phi, theta, psi)^T m_E            [uT]
  with R = :func:`plant_fmu.dynamics.rotation_body_to_earth` (eq. (25), body ->
  earth) and m_E = :data:`sensors_fmu.models.MAG_FIELD_EARTH_UT`;
* gyroscope, "body" (default): omega_B = W(phi, theta) eta_dot      [rad/s]
  with W = :func:`plant_fmu.dynamics.euler_rates_to_body_rates`;
  "euler", eq. (26): eta_dot;
* GPS, eqs. (27)-(28): position q [m] and velocity xi [m/s], identity blocks.

The noise-free values h(X) are the sensor FMU's own functions
(:func:`sensors_fmu.models.magnetometer_floats`, ``gyroscope_floats``): the
estimator's measurement model and the simulated sensor are one implementation.
This module adds the Jacobians dh/dX, derived by hand:

With a = cp mx + sp my (field along the heading) and b = cp my - sp mx
(so da/dpsi = b, db/dpsi = -a), c = cos, s = sin, f = phi, t = theta, p = psi:

    m_B = (m1, m2, m3) = R^T m_E = (ct a - st mz,
                                    sf st a + cf b + sf ct mz,
                                    cf st a - sf b + cf ct mz)

    dm_B/dphi   = (0, m3, -m2)
    dm_B/dtheta = (-st a - ct mz, sf m1, cf m1)
    dm_B/dpsi   = (ct b, sf st b - cf a, cf st b + sf a)

and for the body-rate gyro, g = W eta_dot = (p - st r, cf q + sf ct r, -sf q + cf ct r):

    dg/dphi   = (0, g3, -g2),   dg/dtheta = (-ct r, -sf st r, -cf st r),   dg/deta_dot = W.

Two forms are provided: reference functions on arrays (``*_h``, ``*_jacobian``,
full (3, 12) rows, matrix products with dR/d(angle)), and the per-step hot path
:class:`MeasurementStack`, which fills preallocated h (m,) and H (m, 12) from
Python floats.  The tests check both against central differences and against
each other at 1e-12.

Stacking (eqs. (39)-(44)): CEKF1 uses [mag, gyro, GPS position, GPS velocity]
(Z_k1, H_k1, R_k1 = diag(R1, R2, R3, R4)); CEKF2 drops the gyro
(Z_k2, H_k2, R_k2 = diag(R1, R3, R4)).

Skipped channels: GPS rows take part only at steps with a new GPS sample; any
non-finite reading is skipped on its own axis for that step.  A skipped row
keeps a constant size (no reallocation): its row of H and its innovation are
set to zero, which makes the update exactly the one without that row (its
gain column K[:, i] = P H_i^T / R_ii = 0).
"""
from __future__ import annotations

import math
from operator import itemgetter

import numpy as np

from plant_fmu.dynamics import euler_rates_to_body_rates, rotation_body_to_earth
from sensors_fmu.models import MAG_FIELD_EARTH_UT, gyroscope_floats, magnetometer_floats
from estimator_fmu.states import PAPER_LAYOUT, StateLayout

#: Measurement channels, in the CEKF1 stacking order of eq. (41).
CHANNELS: tuple[str, ...] = ("mag", "gyro", "gps_pos", "gps_vel")
#: Channels of each mode: eqs. (39)-(41) and (42)-(44).
CEKF1_CHANNELS: tuple[str, ...] = ("mag", "gyro", "gps_pos", "gps_vel")
CEKF2_CHANNELS: tuple[str, ...] = ("mag", "gps_pos", "gps_vel")
#: Channels that are used only at steps with a new GPS sample.
GPS_CHANNELS: frozenset = frozenset(("gps_pos", "gps_vel"))
#: Name of every measured axis, in the order of the full 12-vector (FMU input names).
AXIS_NAMES: tuple[str, ...] = ("mag_x", "mag_y", "mag_z", "gyro_x", "gyro_y", "gyro_z",
                               "gps_x", "gps_y", "gps_z", "gps_vx", "gps_vy", "gps_vz")
#: Offset of each channel in the full 12-vector.
CHANNEL_OFFSET: dict[str, int] = {ch: 3 * i for i, ch in enumerate(CHANNELS)}


# --------------------------------------------------------------------------- rotation derivatives
def rotation_derivatives(phi: float, theta: float, psi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dR/dphi, dR/dtheta, dR/dpsi of R = rotation_body_to_earth (eq. (25)), each (3, 3).

    Element-wise derivatives of the corrected eq. (25); d(R^T)/d(angle) is the
    transpose of each.
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    d_phi = np.array([
        [0.0, cf * st * cp + sf * sp, -sf * st * cp + cf * sp],
        [0.0, cf * st * sp - sf * cp, -sf * st * sp - cf * cp],
        [0.0, cf * ct, -sf * ct],
    ])
    d_theta = np.array([
        [-st * cp, sf * ct * cp, cf * ct * cp],
        [-st * sp, sf * ct * sp, cf * ct * sp],
        [-ct, -sf * st, -cf * st],
    ])
    d_psi = np.array([
        [-ct * sp, -sf * st * sp - cf * cp, -cf * st * sp + sf * cp],
        [ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
        [0.0, 0.0, 0.0],
    ])
    return d_phi, d_theta, d_psi


# --------------------------------------------------------------------------- reference forms
def magnetometer_h(x: np.ndarray, m_earth_uT=MAG_FIELD_EARTH_UT) -> np.ndarray:
    """Predicted magnetometer reading m_B = R^T m_E [uT], shape (3,), eq. (24).

    Parameters
    ----------
    x : ndarray, shape (12,)
        State [rad, rad/s, m, m/s].
    m_earth_uT : array_like, shape (3,)
        Earth-frame field [uT].
    """
    # eq. (24)-(25): m_B = R_b^T m_E (R_b maps body -> earth)
    return rotation_body_to_earth(x[0], x[1], x[2]).T @ np.asarray(m_earth_uT, dtype=float)


def magnetometer_jacobian(x: np.ndarray, m_earth_uT=MAG_FIELD_EARTH_UT) -> np.ndarray:
    """d m_B / dX, shape (3, 12): the magnetometer row block of eqs. (39), (42).

    Only the angle columns are non-zero: column j = (dR/d eta_j)^T m_E.
    """
    m_e = np.asarray(m_earth_uT, dtype=float)
    H = np.zeros((3, 12))
    for j, dR in enumerate(rotation_derivatives(x[0], x[1], x[2])):
        H[:, j] = dR.T @ m_e
    return H


def gyro_h(x: np.ndarray, model: str = "body") -> np.ndarray:
    """Predicted gyro reading [rad/s], shape (3,): W(phi, theta) eta_dot ("body")
    or eta_dot ("euler", eq. (26))."""
    eta_dot = np.asarray(x[3:6], dtype=float)
    if model == "euler":
        return eta_dot.copy()                                    # eq. (26)
    return euler_rates_to_body_rates(x[0], x[1]) @ eta_dot      # omega_B = W eta_dot


def gyro_jacobian(x: np.ndarray, model: str = "body") -> np.ndarray:
    """d(gyro)/dX, shape (3, 12): the gyroscope row block of eq. (39).

    "body": [dW/dphi eta_dot, dW/dtheta eta_dot, 0 | W | 0 | 0];
    "euler": [0 | I | 0 | 0].
    """
    H = np.zeros((3, 12))
    if model == "euler":
        H[:, 3:6] = np.eye(3)                                    # eq. (26)
        return H
    phi, theta = float(x[0]), float(x[1])
    eta_dot = np.asarray(x[3:6], dtype=float)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    dW_dphi = np.array([[0.0, 0.0, 0.0], [0.0, -sf, cf * ct], [0.0, -cf, -sf * ct]])
    dW_dtheta = np.array([[0.0, 0.0, -ct], [0.0, 0.0, -sf * st], [0.0, 0.0, -cf * st]])
    H[:, 0] = dW_dphi @ eta_dot
    H[:, 1] = dW_dtheta @ eta_dot
    H[:, 3:6] = euler_rates_to_body_rates(phi, theta)
    return H


def gps_position_h(x: np.ndarray) -> np.ndarray:
    """Predicted GPS position q [m], shape (3,), eq. (27)."""
    return np.array(x[6:9], dtype=float)


def gps_velocity_h(x: np.ndarray) -> np.ndarray:
    """Predicted GPS velocity xi [m/s], shape (3,), eq. (28)."""
    return np.array(x[9:12], dtype=float)


def gps_position_jacobian(x: np.ndarray | None = None) -> np.ndarray:
    """dq/dX = [0 0 I 0], shape (3, 12)."""
    H = np.zeros((3, 12))
    H[:, 6:9] = np.eye(3)
    return H


def gps_velocity_jacobian(x: np.ndarray | None = None) -> np.ndarray:
    """dxi/dX = [0 0 0 I], shape (3, 12)."""
    H = np.zeros((3, 12))
    H[:, 9:12] = np.eye(3)
    return H


def stacked_h(x: np.ndarray, channels=CEKF1_CHANNELS, gyro_model: str = "body",
              m_earth_uT=MAG_FIELD_EARTH_UT) -> np.ndarray:
    """Reference stacked prediction h(X), shape (3 * len(channels),) (eqs. (41), (44))."""
    parts = {"mag": lambda: magnetometer_h(x, m_earth_uT), "gyro": lambda: gyro_h(x, gyro_model),
             "gps_pos": lambda: gps_position_h(x), "gps_vel": lambda: gps_velocity_h(x)}
    return np.concatenate([parts[c]() for c in channels])


def stacked_jacobian(x: np.ndarray, channels=CEKF1_CHANNELS, gyro_model: str = "body",
                     m_earth_uT=MAG_FIELD_EARTH_UT) -> np.ndarray:
    """Reference stacked Jacobian H, shape (3 * len(channels), 12): eq. (39) or (42)."""
    parts = {"mag": lambda: magnetometer_jacobian(x, m_earth_uT),
             "gyro": lambda: gyro_jacobian(x, gyro_model),
             "gps_pos": lambda: gps_position_jacobian(x), "gps_vel": lambda: gps_velocity_jacobian(x)}
    return np.vstack([parts[c]() for c in channels])


# --------------------------------------------------------------------------- screening
_ZEROS6 = [0.0] * 6
_USE6 = (1.0,) * 6 + (0.0,) * 6
_NONE_SKIPPED = (False,) * 12


def screen_measurements(z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new: bool,
                        z_out: np.ndarray, valid_out: np.ndarray) -> tuple[bool, ...]:
    """Pack the four sensor 3-vectors into the full 12-vector and decide which axes are used.

    Parameters
    ----------
    z_mag, z_gyro, z_gps_pos, z_gps_vel : sequence of 3 float
        Readings [uT], [rad/s], [m], [m/s].
    gps_new : bool
        True when the GPS values are a new sample; otherwise the GPS rows are
        not used (and not reported as skipped).
    z_out : ndarray, shape (12,)
        Written with the readings; unused axes are set to 0.0 so that no
        non-finite value can enter any product.
    valid_out : ndarray, shape (12,)
        Written with 1.0 for an axis to use and 0.0 for one to skip.

    Returns
    -------
    skipped : tuple of 12 bool
        True for an axis whose reading was due (not a held GPS value) but
        non-finite, in the order of :data:`AXIS_NAMES`.
    """
    vals = [*z_mag, *z_gyro, *z_gps_pos, *z_gps_vel]
    if len(vals) != 12:
        raise ValueError(f"measurements: expected 4 x 3 values, got {len(vals)}")
    # fast path: every due reading finite (a NaN/inf reaches the sum; an overflowing
    # sum of finite values only sends us to the general loop below)
    try:
        due_sum = sum(vals) if gps_new else sum(vals[:6])
    except TypeError:
        due_sum = math.nan
    if math.isfinite(due_sum):
        if gps_new:
            z_out[:] = vals
            valid_out.fill(1.0)
        else:
            z_out[:] = vals[:6] + _ZEROS6
            valid_out[:] = _USE6
        return _NONE_SKIPPED
    n_due = 12 if gps_new else 6          # GPS axes (6..11) are due only on a new sample
    use = [False] * 12
    skipped = [False] * 12
    for i in range(12):
        v = float(vals[i])
        if i < n_due:
            if math.isfinite(v):
                use[i] = True
                vals[i] = v
                continue
            skipped[i] = True
        vals[i] = 0.0
    z_out[:] = vals
    valid_out[:] = use
    return tuple(skipped)


# --------------------------------------------------------------------------- hot path
#: (row in the channel block, column) of the state-dependent entries of the
#: magnetometer rows, in the order MeasurementStack.evaluate lists their values
_MAG_ENTRIES = ((1, 0), (2, 0), (0, 1), (1, 1), (2, 1), (0, 2), (1, 2), (2, 2))
#: the same for the body-rate gyro rows
_GYRO_ENTRIES = ((1, 0), (2, 0), (0, 1), (1, 1), (2, 1), (0, 5), (1, 4), (1, 5), (2, 4), (2, 5))
_NO_VALUES = ()


class MeasurementStack:
    """Stacked measurement model of one CEKF mode, z = h(X) + v (eq. (30)).

    Parameters
    ----------
    channels : sequence of str
        Subset of :data:`CHANNELS` in stacking order, e.g. :data:`CEKF1_CHANNELS`
        (eqs. (39)-(41)) or :data:`CEKF2_CHANNELS` (eqs. (42)-(44)).
    r_by_channel : dict
        Variance of each channel: mag [uT^2], gyro [(rad/s)^2], gps_pos [m^2],
        gps_vel [(m/s)^2].
    gyro_model : {"body", "euler"}
        Gyroscope model (see module docstring).
    m_earth_uT : array_like, shape (3,)
        Earth-frame magnetic field [uT].
    layout : StateLayout
        The filter's states (estimator_fmu.states).  With bias states the readings are
        modelled as z_gyro = W eta_dot + b_g and z_mag = R^T m_E + b_m, and H has an
        identity block in the bias columns; the default is the paper's 12 states.

    Attributes
    ----------
    n_rows : int
        m = 3 * len(channels).
    r_diag : ndarray, shape (m,)
        Diagonal of R_k1 (eq. (40)) or R_k2 (eq. (43)).
    full_index : ndarray of int, shape (m,)
        Row of each stacked measurement in the full 12-vector (:data:`AXIS_NAMES`).
    offset : dict
        First stacked row of each channel.
    """

    def __init__(self, channels=CEKF1_CHANNELS, r_by_channel=None, gyro_model: str = "body",
                 m_earth_uT=MAG_FIELD_EARTH_UT, layout: StateLayout = PAPER_LAYOUT) -> None:
        channels = tuple(channels)
        if not channels or len(set(channels)) != len(channels) or any(c not in CHANNELS for c in channels):
            raise ValueError(f"channels: must be distinct entries of {CHANNELS}, got {channels!r}")
        if gyro_model not in ("body", "euler"):
            raise ValueError(f"gyro_model: must be 'body' or 'euler', got {gyro_model!r}")
        r_by_channel = {"mag": 0.3, "gyro": 0.05, "gps_pos": 0.1, "gps_vel": 0.1} \
            if r_by_channel is None else dict(r_by_channel)
        for c in channels:
            v = r_by_channel.get(c)
            if v is None or not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"r_by_channel[{c!r}]: must be finite and > 0, got {v!r}")
        m_e = np.asarray(m_earth_uT, dtype=float)
        if m_e.shape != (3,) or not np.all(np.isfinite(m_e)):
            raise ValueError(f"m_earth_uT: must be 3 finite values [uT], got {m_earth_uT!r}")
        self.channels = channels
        self.gyro_model = gyro_model
        self.layout = layout
        self.n_x = nx = layout.n
        self.n_rows = 3 * len(channels)
        self.offset = {c: 3 * i for i, c in enumerate(channels)}
        self.r_diag = np.repeat([float(r_by_channel[c]) for c in channels], 3)
        self.full_index = np.concatenate([np.arange(3) + CHANNEL_OFFSET[c] for c in channels])
        self._m_e = tuple(float(v) for v in m_e)
        self._body = gyro_model == "body"
        self._i_mag = self.offset.get("mag")
        self._i_gyro = self.offset.get("gyro")
        # bias states this stack's readings depend on (None: not modelled / not in the stack)
        self._bg = layout.offset("gyro_bias") if self._i_gyro is not None else None
        self._bm = layout.offset("mag_bias") if self._i_mag is not None else None
        self._ks = layout.offset("gyro_scale") if self._i_gyro is not None else None
        self._augmented = layout.augmented
        # hot path: h is picked from the full 12-vector (mag, gyro, gps_pos, gps_vel) ...
        fi = self.full_index.tolist()
        self._identity = fi == list(range(12))
        self._pick_h = itemgetter(*fi)
        # ... and the state-dependent entries of H are put in one call at these flat
        # indices, in the order of evaluate()'s value list (mag entries, then gyro)
        idx = []
        if self._i_mag is not None:
            i = self._i_mag
            idx += [(i + r) * nx + c for r, c in _MAG_ENTRIES]
        if self._i_gyro is not None and self._body:
            i = self._i_gyro
            idx += [(i + r) * nx + c for r, c in _GYRO_ENTRIES]
        if self._ks is not None:
            # z_gyro = (1 + k) g + b_g: every gyro entry of H is scaled by its row's 1 + k
            # (the constant ones become state-dependent) and dz/dk = diag(g)
            i, ks = self._i_gyro, self._ks
            const = ((0, 3),) if self._body else ((0, 3), (1, 4), (2, 5))
            idx += [(i + r) * nx + c for r, c in const] + [(i + r) * nx + ks + r for r in range(3)]
            self._gyro_rows = tuple(r for r, _c in _GYRO_ENTRIES) if self._body else ()
            self._n_const = len(const)
        self._H_idx = np.array(idx, dtype=np.intp)

    def new_jacobian(self) -> np.ndarray:
        """A (m, n_x) H with the constant entries set (GPS identity blocks, the
        constant entries of the magnetometer and body-gyro rows, the gyro
        identity block of the "euler" model and the identity blocks of the bias
        states); :meth:`evaluate` fills the rest."""
        H = np.zeros((self.n_rows, self.n_x))
        for c in ("gps_pos", "gps_vel"):
            if c in self.offset:
                i, j = self.offset[c], 6 if c == "gps_pos" else 9
                H[i:i + 3, j:j + 3] = np.eye(3)
        if self._i_gyro is not None:
            i = self._i_gyro
            if self._body:
                H[i, 3] = 1.0                                    # d g1 / d phi_dot
            else:
                H[i:i + 3, 3:6] = np.eye(3)                      # eq. (26)
        if self._bg is not None:
            i = self._i_gyro
            H[i:i + 3, self._bg:self._bg + 3] = np.eye(3)        # d z_gyro / d b_g
        if self._bm is not None:
            i = self._i_mag
            H[i:i + 3, self._bm:self._bm + 3] = np.eye(3)        # d z_mag / d b_m
        return H

    def evaluate(self, x: np.ndarray, h_out: np.ndarray, H_out: np.ndarray) -> None:
        """Fill h(X) (m,) and the state-dependent entries of H = dh/dX (m, n_x) in place.

        ``H_out`` must come from :meth:`new_jacobian` (its constant entries are
        not rewritten).
        """
        if self._augmented:
            xs = x.tolist()
            phi, theta, psi, p, q, r, px, py, pz, vx, vy, vz = xs[:12]
        else:
            phi, theta, psi, p, q, r, px, py, pz, vx, vy, vz = x.tolist()
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        if self._i_mag is not None:
            mx, my, mz = self._m_e
            # eq. (24): m_B = R^T m_E
            m1, m2, m3 = magnetometer_floats(phi, theta, psi, mx, my, mz)
            cp, sp = math.cos(psi), math.sin(psi)
            a = cp * mx + sp * my          # horizontal field component along the heading
            b = cp * my - sp * mx          # d a / d psi
            t1 = ct * a - st * mz          # = m1
            Hmag = (
                # d m_B / d phi = (0, m3, -m2)
                m3, -m2,
                # d m_B / d theta = (-st a - ct mz, sf t1, cf t1)
                -st * a - ct * mz, sf * t1, cf * t1,
                # d m_B / d psi = (ct b, sf st b - cf a, cf st b + sf a)
                ct * b, sf * st * b - cf * a, cf * st * b + sf * a,
            )
        else:
            m1 = m2 = m3 = 0.0
            Hmag = _NO_VALUES
        if self._i_gyro is not None:
            g1, g2, g3 = gyroscope_floats(phi, theta, p, q, r, self._body)
            if self._body:
                Hgyro = (
                    # d g / d phi = (0, g3, -g2)
                    g3, -g2,
                    # d g / d theta = (-ct r, -sf st r, -cf st r)
                    -ct * r, -sf * st * r, -cf * st * r,
                    # d g / d eta_dot = W(phi, theta) (W[0, 0] = 1 is constant)
                    -st, cf, sf * ct, -sf, cf * ct,
                )
            else:
                Hgyro = _NO_VALUES
        else:
            g1 = g2 = g3 = 0.0
            Hgyro = _NO_VALUES
        if self._bm is not None:                  # z_mag = R^T m_E + b_m
            j = self._bm
            m1, m2, m3 = m1 + xs[j], m2 + xs[j + 1], m3 + xs[j + 2]
        if self._ks is not None:                  # z_gyro = (1 + k) W eta_dot (+ b_g below)
            j = self._ks
            s = (1.0 + xs[j], 1.0 + xs[j + 1], 1.0 + xs[j + 2])
            Hgyro = (tuple(v * s[r] for v, r in zip(Hgyro, self._gyro_rows)) + s[:self._n_const]
                     + (g1, g2, g3))
            g1, g2, g3 = s[0] * g1, s[1] * g2, s[2] * g3
        if self._bg is not None:                  # z_gyro = W eta_dot + b_g
            j = self._bg
            g1, g2, g3 = g1 + xs[j], g2 + xs[j + 1], g3 + xs[j + 2]
        # h in the full order, eqs. (24), (26)-(28); picked into this stack's rows
        h_full = (m1, m2, m3, g1, g2, g3, px, py, pz, vx, vy, vz)
        h_out[:] = h_full if self._identity else self._pick_h(h_full)
        H_out.put(self._H_idx, Hmag + Hgyro)

    def gather(self, z_full: np.ndarray, valid_full: np.ndarray, z_out: np.ndarray,
               mask_out: np.ndarray) -> None:
        """Select this stack's rows of the full 12-vectors from :func:`screen_measurements`.

        Parameters
        ----------
        z_full, valid_full : ndarray, shape (12,)
            Screened readings and use flags (1.0 / 0.0).
        z_out, mask_out : ndarray, shape (m,)
            Written in place: Z_k of eq. (41) / (44) and the row mask.
        """
        if self._identity:
            z_out[:] = z_full
            mask_out[:] = valid_full
        else:
            z_full.take(self.full_index, out=z_out)
            valid_full.take(self.full_index, out=mask_out)
