"""Filter tuning of both CEKFs (Table 5, section 4): Q, R, X0, P0, the gyro model, the
augmented states and the process model's airframe (:class:`FilterTuning`).

Units: Q (process noise, eq. (37)) is the *discrete* covariance added at every prediction
step of Ts = 0.01 s, per block of the state X = [eta, omega, q, xi] (eq. (31)): Q1 [rad^2]
angles, Q2 [(rad/s)^2] angle rates, Q3 [m^2] position, Q4 [(m/s)^2] velocity.  R: see
estimator_fmu.config_noise.  X0 [rad, rad/s, m, m/s] and P0 (a variance in the unit of each
state, squared).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimator_fmu.config_checks import ConfigError, _choice, _finite, _nonneg, _positive
from estimator_fmu.config_noise import TABLE5_R

#: Table 5 process-noise presets (Q1, Q2, Q3, Q4): rad^2, (rad/s)^2, m^2, (m/s)^2 per step.
Q_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "not_optimized": (7.61e-11, 6.72e-7, 2.44e-8, 2.70e-10),
    "optimized": (9.39e-7, 1.00e-7, 2.78e-6, 8.36e-5),   # GWO-optimised (section 3.3)
}

#: Initial state estimate of section 4: yaw estimate -pi/3 rad, everything else 0.
X0_PAPER: tuple[float, ...] = (0.0, 0.0, -math.pi / 3.0) + (0.0,) * 9

GYRO_MODELS = ("body", "euler")

#: per-step process noise of the augmented blocks (FilterTuning fields), in StateLayout block order
AUGMENTED_Q: tuple[str, ...] = ("Q_gyro_bias", "Q_mag_bias", "Q_dist_torque", "Q_dist_force", "Q_drag",
                                "Q_wind", "Q_gyro_scale", "Q_torque_gain", "Q_gust", "Q_force_gain")
#: their initial variances
AUGMENTED_P0: tuple[str, ...] = ("P0_gyro_bias", "P0_mag_bias", "P0_dist_torque", "P0_dist_force", "P0_drag",
                                 "P0_wind", "P0_gyro_scale", "P0_torque_gain", "P0_gust", "P0_force_gain")
#: FilterTuning fields of the process model's airframe (plant_fmu.airframe)
PROCESS_AIRFRAME: tuple[str, ...] = ("process_rotor_drag_kd", "process_inflow_kz", "process_rotor_radius_m",
                                     "process_tau_motor_s", "process_rotor_k_eta")


def _check_tuning(t) -> None:
    """Check and normalise the fields of FilterTuning ``t`` (its ``__post_init__``)."""
    for name in ("Q1", "Q2", "Q3", "Q4") + AUGMENTED_Q:
        object.__setattr__(t, name, _nonneg(name, getattr(t, name)))
    for name in ("bias_learning_start_s", "Q2_cekf2", "Q2_cekf2_from_s", "torque_gain_lookback_s"):
        object.__setattr__(t, name, _nonneg(name, getattr(t, name)))
    object.__setattr__(t, "gust_state_tau_s", _positive("gust_state_tau_s", t.gust_state_tau_s))
    for name in ("R1", "R2", "R3", "R4", "P0") + AUGMENTED_P0:
        object.__setattr__(t, name, _positive(name, getattr(t, name)))
    for name in ("gyro_bias_states", "mag_bias_states", "disturbance_states", "drag_state", "wind_states",
                 "gyro_scale_states", "torque_gain_states", "gust_states", "torque_gain_all_terms",
                 "force_gain_states"):
        if not isinstance(getattr(t, name), (bool, np.bool_)):
            raise ConfigError(name, f"must be True or False, got {getattr(t, name)!r}")
        object.__setattr__(t, name, bool(getattr(t, name)))
    for name in PROCESS_AIRFRAME:
        v = getattr(t, name)
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise ConfigError(name, f"must be a real number, got {v!r}")
    try:
        af = t.process_airframe()
    except ValueError as e:
        # name the field the user set (process_<x>), not the Airframe's own (<x>)
        msg = str(e)
        for name in PROCESS_AIRFRAME:
            own = "Airframe." + name[len("process_"):] + " "
            if msg.startswith(own):
                raise ConfigError(name, msg[len(own):]) from None
        raise ConfigError("process_airframe", msg) from None
    if (af.rotor_drag_kd > 0.0 or af.inflow_kz > 0.0 or af.rotor_radius_m > 0.0) and t.drag_state:
        raise ConfigError("drag_state", "the drag state and the process model's rotor drag "
                          "(process_rotor_drag_kd, process_inflow_kz, process_rotor_radius_m) model "
                          "the same force; switch one off")
    if t.wind_states and not af.rotor_drag_kd > 0.0:
        raise ConfigError("wind_states", "the wind states need rotor drag in the process model "
                          "(process_rotor_drag_kd > 0): without it the wind barely enters the model and "
                          "is not observable")
    if t.force_gain_states and t.drag_state:
        raise ConfigError("force_gain_states", "the force gain scales the process model's own drag, not the "
                          "drag state's (an acceleration of its own); switch one off")
    if t.gust_states and not t.wind_states:
        raise ConfigError("gust_states", "the gust states ride on the wind states (the drag sees w + g): "
                          "set wind_states = true")
    try:
        x0 = tuple(t.X0)
    except TypeError:
        raise ConfigError("X0", f"must be a sequence of 12 reals, got {t.X0!r}") from None
    if len(x0) != 12:
        raise ConfigError("X0", f"must have 12 entries, got {len(x0)}")
    x0 = tuple(_finite(f"X0[{i}]", v) for i, v in enumerate(x0))
    for i in (0, 1):
        if not -0.5 * math.pi < x0[i] < 0.5 * math.pi:
            raise ConfigError(f"X0[{i}]", f"must be in (-pi/2, pi/2) rad, got {x0[i]!r}")
    object.__setattr__(t, "X0", x0)
    _choice("gyro_model", t.gyro_model, GYRO_MODELS)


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
        _check_tuning(self)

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
