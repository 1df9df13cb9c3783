"""State layout of a CEKF: the paper's 12 states and the optional augmented ones.

X = [eta (3), eta_dot (3), q (3), xi (3)] (eq. (31)) is the paper's state.  Issue 14
adds optional blocks, appended in this order when switched on:

* ``gyro_bias``: b_g [rad/s], the gyroscope's bias, z_gyro = W eta_dot + b_g + v
  (a random walk: constant over a step, Phi block = I);
* ``gyro_scale``: k_g [1], the gyroscope's scale-factor error per axis,
  z_gyro = (1 + k_g) * (W eta_dot) + b_g (element-wise; a random walk).  At the body
  rates of a chattering SMC (hundreds of deg/s) a 1-2 % error is 50 times the noise;
* ``mag_bias``: b_m [uT], the magnetometer's hard-iron offset, z_mag = R^T m_E + b_m + v
  (random walk);
* ``disturbance``: d_eta [rad/s^2], an unmodelled angular acceleration on eta_ddot, and
  d_xi [m/s^2], an unmodelled acceleration (force / mass, earth frame) on xi_dot: the
  forces and torques eqs. (1)-(4) lack (rotor drag, wind, a mass error) as random walks;
* ``drag``: c_d [1/s], a horizontal drag per unit mass, xi_dot += -c_d (x_dot, y_dot, 0):
  rotor drag (Martin & Salaun 2010), which grows with the airspeed, in the linear form the
  paper's own translational drag has (its Kfd / m is 400 times smaller than a rotor's);
  one state, a random walk.  Unlike d_xi it follows the velocity's direction without lag;
* ``wind``: (w_x, w_y) [m/s], the horizontal wind (earth frame), on which the process
  model's drag acts (air velocity xi - w, eqs. (2), (4) and the airframe's rotor drag,
  plant_fmu.airframe); a random walk.  Only with rotor drag in the process model
  (FilterTuning.process_rotor_drag_kd): without it the wind barely enters the model.
* ``torque_gain``: k_tau [1], the fractional error of the model's torque-to-angular-
  acceleration gains b1, b2, b3 (d / I_x, d / I_y, 1 / I_z, eq. (1)) per axis:
  eta_ddot += k_tau * (b1 u2, b2 u3, b3 u4), so that the true inertia is I / (1 + k_tau);
  a random walk.  Learned while the gyro sees the rates the torques make; a filter without
  the gyro (CEKF2) takes CEKF1's value when the gyro is declared failed
  (:class:`~estimator_fmu.ftcekf.FTCEKF`).  With ``torque_gain_all_terms`` k_tau scales every
  term of eq. (1) divided by an inertia (the rotor friction a2 p^2, a5 q^2, a8 r^2 and the
  gyroscopic a3, a6 Omega_bar terms too), so that a uniform inertia error is exactly k_tau;
* ``gust``: (g_x, g_y) [m/s], horizontal gusts (earth frame) on top of the wind states: the
  process model's drag sees xi - (w + g); first-order Gauss-Markov, g_{k+1} = exp(-Ts / tau) g_k
  + w_k (FilterTuning.gust_state_tau_s), where the wind is a random walk.  Needs the wind states;
* ``force_gain``: k_F [1], the fractional error of the model's force-to-acceleration gain 1 / m
  (eqs. (2), (4)): every translational force per unit mass (the thrust, the paper's and the
  rotor's drag) is (1 + k_F) times the model's, so that the true mass is m / (1 + k_F); a random
  walk.  The GPS sees it without the gyro (a vertical acceleration), so both filters learn it.

With every block off the layout is the paper's and the filter takes its 12-state path,
bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

N_BASE = 12
#: names of the augmented blocks, in the order they are appended
BLOCKS: tuple[str, ...] = ("gyro_bias", "gyro_scale", "mag_bias", "dist_torque", "dist_force", "drag", "wind",
                           "torque_gain", "gust", "force_gain")
#: number of states of each block
BLOCK_SIZES: dict[str, int] = {"gyro_bias": 3, "gyro_scale": 3, "mag_bias": 3, "dist_torque": 3, "dist_force": 3, "drag": 1,
                               "wind": 2, "torque_gain": 3, "gust": 2, "force_gain": 1}
#: unit of each augmented block's states (FMU variable names carry it)
BLOCK_UNITS: dict[str, str] = {"gyro_bias": "rad/s", "gyro_scale": "1", "mag_bias": "uT", "dist_torque": "rad/s2",
                               "dist_force": "m/s2", "drag": "1/s", "wind": "m/s", "torque_gain": "1", "gust": "m/s",
                               "force_gain": "1"}


@dataclass(frozen=True)
class StateLayout:
    """Which augmented blocks a filter carries (all off: the paper's 12 states)."""

    gyro_bias: bool = False
    mag_bias: bool = False
    disturbance: bool = False
    drag: bool = False
    wind: bool = False
    gyro_scale: bool = False
    torque_gain: bool = False
    gust: bool = False
    force_gain: bool = False

    def blocks(self) -> tuple[str, ...]:
        """The augmented blocks switched on, in state order."""
        on = {"gyro_bias": self.gyro_bias, "gyro_scale": self.gyro_scale, "mag_bias": self.mag_bias,
              "dist_torque": self.disturbance, "dist_force": self.disturbance, "drag": self.drag,
              "wind": self.wind, "torque_gain": self.torque_gain,
              "gust": self.gust, "force_gain": self.force_gain}
        return tuple(b for b in BLOCKS if on[b])

    @property
    def n(self) -> int:
        """Number of states (12 + the blocks' sizes)."""
        return N_BASE + sum(BLOCK_SIZES[b] for b in self.blocks())

    @property
    def augmented(self) -> bool:
        return self.n > N_BASE

    def mask_without(self, blocks) -> list[float]:
        """n values: 0.0 on the states of ``blocks`` (those switched on), 1.0 elsewhere."""
        m = [1.0] * self.n
        for b in blocks:
            o = self.offset(b)
            if o is not None:
                m[o:o + BLOCK_SIZES[b]] = [0.0] * BLOCK_SIZES[b]
        return m

    def state_names(self, names: dict) -> list[str]:
        """The augmented states' names in state order, from ``{block: (name per state, ...)}``."""
        return [n for b in self.blocks() for n in names[b]]

    def offset(self, block: str) -> int | None:
        """First state index of ``block``, None when it is off."""
        o = N_BASE
        for b in self.blocks():
            if b == block:
                return o
            o += BLOCK_SIZES[b]
        return None


PAPER_LAYOUT = StateLayout()
