"""FTCEKF's time schedules: the time base (an integer step counter, rebased when the period
changes), the bias states held until FilterTuning.bias_learning_start_s, and CEKF2's own
rate process noise from FilterTuning.Q2_cekf2_from_s.  A part of
:class:`estimator_fmu.ftcekf.FTCEKF` (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

import math

import numpy as np

#: Augmented blocks held (zero gain, their P kept in S) until FilterTuning.bias_learning_start_s.
HELD_BLOCKS: tuple[str, ...] = ("gyro_bias", "gyro_scale", "mag_bias", "wind", "torque_gain", "gust", "force_gain")


class ScheduleMixin:
    """Time base and the switches at fixed times (bias learning, CEKF2's rate noise)."""

    def _init_schedules(self, tuning, lay) -> None:
        self._n_steps = 0          # filter periods since the time base
        self._t_base_s = 0.0       # time base [s] (rebased when the period changes)
        self._dt_s: float | None = None
        self._hold_until_s: float | None = None
        self._hold_mask: np.ndarray | None = None
        hold = np.array(lay.mask_without(HELD_BLOCKS))
        if hold.min() == 0.0 and tuning.bias_learning_start_s > 0.0:
            self._hold_until_s = tuning.bias_learning_start_s
            self._hold_mask = hold
            self._set_hold(True)
        # CEKF2's rate process noise Q2_cekf2 from Q2_cekf2_from_s (FilterTuning): _q2_from_s is
        # the switch still to come (None once CEKF2 flies its own Q, or without one)
        self._q2_own = self.cekf2 is not None and tuning.Q2_cekf2 > 0.0
        self._q2_from_s: float | None = None
        if self._q2_own:
            if tuning.Q2_cekf2_from_s > 0.0:
                self._q2_from_s = tuning.Q2_cekf2_from_s
            else:
                self.cekf2.set_process_noise(tuning.q_diag_cekf2())
        self._next_switch_s = math.inf
        self._schedule()

    def _schedule(self) -> None:
        """The time of the next switch still to come [s] (inf: none)."""
        times = [t for t in (self._hold_until_s, self._q2_from_s) if t is not None]
        self._next_switch_s = min(times) if times else math.inf

    def _run_schedules(self, t_k: float) -> None:
        """The switches due at ``t_k`` [s] (called once ``t_k`` reaches the next one)."""
        if self._hold_until_s is not None and t_k >= self._hold_until_s:
            self._hold_until_s = None           # the bias states learn from now on
            self._set_hold(False)
        if self._q2_from_s is not None and t_k >= self._q2_from_s:
            self._q2_from_s = None              # CEKF2 has come in from X0: its own rate noise
            if self._ft:
                self._set_process_noise()
            else:
                self.cekf2.set_process_noise(self.tuning.q_diag_cekf2())
        self._schedule()

    def _set_hold(self, on: bool) -> None:
        for f in (self.cekf1, self.cekf2):
            if f is not None:
                f.learn_mask = self._hold_mask if on else None

    # ------------------------------------------------------------------ info
    @property
    def time_s(self) -> float:
        """Time t_k of the current estimate [s] (0 + n Ts from an integer counter)."""
        return self._t_base_s if self._dt_s is None else self._t_base_s + self._n_steps * self._dt_s
