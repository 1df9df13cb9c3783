"""Fault-tolerant CEKF (FTCEKF, section 3.2, Fig. 3): CEKF1 + CEKF2 + gyro fault detector.

Scenario "cekf1" (paper's Scenario 1): CEKF1 alone (gyro always used, no
switching); the detector still computes its statistic and flag.
Scenario "ftcekf" (Scenario 2): CEKF1 is active until the detector declares a
gyro fault, then CEKF2 (magnetometer + GPS, eqs. (42)-(44)) is.

Timing of :meth:`FTCEKF.step` (one call per filter period Ts, the project's
Gauss-Seidel order plant -> sensors -> estimator -> controller): u is the input
that was held over the period just ended, [t_{k-1}, t_k], and the readings are
measurements of the state at its end t_k.  The call (i) projects every running
filter ahead from t_{k-1} to t_k with u (eqs. (36)-(38)), (ii) screens the
readings, (iii) forms CEKF1's innovation and S (eq. (45)) and runs the detector
on them *before* any update, (iv) updates each running filter (eqs. (33)-(35)),
and (v) switches mode if a fault was just declared.  Afterwards :attr:`x_hat`
is the active filter's estimate at t_k given z_1..z_k, which the controller
uses for the command over [t_k, t_{k+1}].  Before the first call the estimate
is X0 at t_0 = 0.
"""
from __future__ import annotations

import math

import numpy as np

from plant_fmu.dynamics import QuadrotorModel
from plant_fmu.params import QuadrotorParams, TABLE4
from sensors_fmu.models import MAG_FIELD_EARTH_UT
from estimator_fmu.config import (SCENARIOS, ConfigError, DetectorConfig, FaultToleranceConfig, FilterTuning,
                                  resolve_profile_tests)
from estimator_fmu.detector import GyroFaultDetector
from estimator_fmu.ekf import CEKF, N_X
from estimator_fmu.measurement import CEKF1_CHANNELS, CEKF2_CHANNELS, MeasurementStack, screen_measurements
from estimator_fmu.monitor import nis3_flat
# the estimator's concerns, one module each (the class below is their union)
from estimator_fmu.ftcekf_handover import HANDOVER_REASONS, HandoverMixin
from estimator_fmu.ftcekf_history import HistoryMixin
from estimator_fmu.ftcekf_isolation import ISOLATION_MARGIN, IsolationMixin
from estimator_fmu.ftcekf_outputs import SENSOR_BITS, OutputsMixin
from estimator_fmu.ftcekf_schedules import HELD_BLOCKS, ScheduleMixin
from estimator_fmu.ftcekf_sensors import _NON_GYRO, _WINDOW_CODES, SensorTestsMixin
from estimator_fmu.ftcekf_gyro import _GYRO_REASON_TEST, GyroMixin
from estimator_fmu.ftcekf_mag import MagMixin
from estimator_fmu.ftcekf_gps import GpsMixin
from estimator_fmu.ftcekf_state import STATE_VERSION, StateMixin

__all__ = ["FTCEKF", "HANDOVER_REASONS", "HELD_BLOCKS", "ISOLATION_MARGIN", "SENSOR_BITS", "STATE_VERSION",
           "_GYRO_REASON_TEST", "_NON_GYRO", "_WINDOW_CODES"]


class FTCEKF(SensorTestsMixin, GyroMixin, MagMixin, GpsMixin, HistoryMixin, IsolationMixin, HandoverMixin, ScheduleMixin, OutputsMixin,
             StateMixin):
    """Fault-tolerant attitude/state estimator of the paper.

    Parameters
    ----------
    tuning : FilterTuning
        Q, R, X0, P0 and gyro model (Table 5, section 4).
    detector : DetectorConfig
        Detector mode and thresholds.
    scenario : {"cekf1", "ftcekf"}
        Scenario 1 (CEKF1 only) or 2 (FTCEKF with switching).
    params : QuadrotorParams
        Parameters of the filter's process model (Table 4 by default; change
        them for model-mismatch studies).
    m_earth_uT : array_like, shape (3,)
        Earth-frame magnetic field the filter assumes [uT].
    monitor : DetectorConfig, optional
        A second detector fed the very same CEKF1 innovations and S as
        ``detector`` but passive: its flag never switches the filter (it is in
        :attr:`monitor`).  For comparing two detectors on the same flights
        (campaigns); None (default) runs none.
    noise_profile : str
        The sensor profile (sensors_fmu.models.NOISE_PROFILES name, or any other
        name for sensors of none of them) that fills the tests' settings left None:
        quantization step and noise of the gyro and magnetometer, and the NIS
        calibration length (config.resolve_profile_tests).  "paper": none.

    Notes
    -----
    Keeping CEKF2 warm: in scenario "ftcekf" CEKF2 runs in parallel with CEKF1
    from t = 0 on the magnetometer and GPS only, and at the switch the output is
    simply handed over to it.  CEKF2 has never seen a gyro reading, so nothing
    the failed gyro produced between the onset of the fault and its (possibly
    late) detection can have reached it, and it is already converged and
    consistent (its own P) at the switch.  Initialising CEKF2 from CEKF1's
    state at the switch would import exactly that corruption (after a zero-gyro
    failure CEKF1 has pulled its rates, then its angles, towards the wrong
    values for the whole detection delay); copying a stored pre-fault CEKF1
    state instead would need the unknown onset time and would discard every
    measurement since.  The price of the parallel filter is a second update
    and prediction per step.  After the switch CEKF1 keeps running as a shadow
    so the detector statistic stays available for plotting; it is frozen if
    it ever becomes non-finite.

    The concerns are one module each (as ArduPilot's NavEKF3 spreads its core over a file
    per fusion concern): the per-sensor test wiring (estimator_fmu.ftcekf_sensors) and each
    aiding sensor's own part (ftcekf_gyro, ftcekf_mag, ftcekf_gps), history
    and replay (ftcekf_history), leave-one-out isolation (ftcekf_isolation), the hand-over
    policies (ftcekf_handover), the time schedules (ftcekf_schedules), the outputs
    (ftcekf_outputs) and the state save/restore (ftcekf_state); this module holds the
    construction and the step.
    """

    def __init__(self, tuning: FilterTuning = FilterTuning(), detector: DetectorConfig = DetectorConfig(),
                 scenario: str = "ftcekf", params: QuadrotorParams = TABLE4,
                 m_earth_uT=MAG_FIELD_EARTH_UT, monitor: DetectorConfig | None = None,
                 fault_tolerance: FaultToleranceConfig | None = None, noise_profile: str = "paper") -> None:
        if scenario not in SCENARIOS:
            raise ConfigError("scenario", f"must be one of {', '.join(SCENARIOS)}; got {scenario!r}")
        if not isinstance(tuning, FilterTuning):
            raise ValueError(f"tuning must be a FilterTuning, got {type(tuning).__name__}")
        if not isinstance(params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {type(params).__name__}")
        self.tuning = tuning
        self.scenario = scenario
        self.params = params
        self.model = QuadrotorModel(params)
        r = tuning.r_by_channel()
        q = tuning.q_diag()
        m_e = tuple(float(v) for v in np.asarray(m_earth_uT, dtype=float))
        self._m_e = m_e
        self.layout = lay = tuning.layout()
        p0 = tuning.p0()
        af = tuning.process_airframe()
        self.cekf1 = CEKF(self.model, MeasurementStack(CEKF1_CHANNELS, r, tuning.gyro_model, m_e, lay),
                          q, tuning.X0, p0, af, tuning.gust_state_tau_s, tuning.torque_gain_all_terms)
        self.cekf2 = (CEKF(self.model, MeasurementStack(CEKF2_CHANNELS, r, tuning.gyro_model, m_e, lay),
                           tuning.q_diag_cekf2(switched=False), tuning.X0, tuning.p0_cekf2(), af,
                           tuning.gust_state_tau_s, tuning.torque_gain_all_terms)
                      if scenario == "ftcekf" else None)
        if not isinstance(detector, DetectorConfig):
            raise ValueError(f"detector must be a DetectorConfig, got {type(detector).__name__}")
        self.noise_profile = str(noise_profile)
        detector = resolve_profile_tests(detector, "gyro", self.noise_profile)
        self.detector = GyroFaultDetector(detector)
        #: the gyro's range [rad/s] (0: none): a reading at it is a clipped one, not a
        #: measurement of the rate, and the filters do not fuse that axis (the detector
        #: still sees it, and its stuck check knows the clip value)
        self._gyro_sat = float(detector.saturation or 0.0)
        self.monitor = (None if monitor is None
                        else GyroFaultDetector(resolve_profile_tests(monitor, "gyro", self.noise_profile)))
        g = self.cekf1.stack.offset["gyro"]
        self._gyro = slice(g, g + 3)
        # h_gyro(X_bar) enters only the paper detector with w = the prediction
        self._need_h_gyro = any(d is not None and d.mode == "paper" and d.paper_w_source == "predicted"
                                for d in (detector, monitor))
        # readings and use flags in one buffer (one copy per step into the history)
        self._zv = np.zeros(24)
        self._z = self._zv[:12]
        self._valid = self._zv[12:]
        # read-only views of each filter's estimate of the 12 paper states (the filters
        # update x in place; augmented states are in :meth:`augmented_estimate`)
        self._x_views = []
        for f in (self.cekf1, self.cekf2):
            v = None
            if f is not None:
                v = f.x[:N_X]
                v.flags.writeable = False
            self._x_views.append(v)
        self._init_schedules(tuning, lay)
        self.active_mode = 1
        self.skipped: tuple[bool, ...] = (False,) * 12
        self._overridden = False     # a leave-one-out replay named another sensor (this step)
        self._init_fault_tolerance(fault_tolerance, detector, r, m_e)
        self._init_handover()
        #: the step's fusion path, chosen once: every sensor monitored (docs/fault-tolerance.md)
        #: or the paper's gyro-only scheme
        self._fuse = self._step_ft if self._ft else self._step_paper
        #: the every-sensor layer's history is still to allocate (at the first step's period)
        self._need_ring = bool(self._ft)

    # ------------------------------------------------------------------ step
    def step(self, z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new: bool, u, dt: float,
             n_predict: int = 1) -> None:
        """One filter period: project ahead, detect, update, switch (see module doc).

        Parameters
        ----------
        z_mag : sequence of 3 float
            Magnetometer reading at t_k, body frame [uT].
        z_gyro : sequence of 3 float
            Gyroscope reading at t_k [rad/s].
        z_gps_pos, z_gps_vel : sequence of 3 float
            GPS position [m] and velocity [m/s] at t_k, earth frame.
        gps_new : bool
            True when the GPS values are a new sample (else they are not used).
        u : sequence of 4 float
            Input U [N, N, N, N.m] held over the prediction [t_{k-1}, t_k].
        dt : float
            Filter period Ts [s] (0.01 in the paper).
        n_predict : int
            Prediction steps of ``dt`` before the update (> 1 when a
            communication step spans several filter periods): t_k = t_{k-1} + n_predict dt.

        Raises
        ------
        ValueError
            If ``dt`` is not finite and > 0, ``n_predict`` < 1 or ``u`` is not 4
            finite values (nothing is changed then).
        """
        dt = float(dt)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt: must be finite and > 0 s, got {dt!r}")
        if int(n_predict) != n_predict or n_predict < 1:
            raise ValueError(f"n_predict: must be an integer >= 1, got {n_predict!r}")
        u_t = tuple(map(float, u))
        # (a NaN/inf reaches the sum; only an overflowing sum needs the per-value check)
        if len(u_t) != 4 or not (math.isfinite(u_t[0] + u_t[1] + u_t[2] + u_t[3])
                                 or all(math.isfinite(v) for v in u_t)):
            raise ValueError(f"u: must be 4 finite values [N, N, N, N.m], got {u_t!r}")
        if self._dt_s is None:
            self._dt_s = dt
        elif dt != self._dt_s:
            self._t_base_s = self.time_s          # re-base the integer counter on the new period
            self._n_steps = 0
            self._dt_s = dt
        if self._need_ring:
            self._alloc_history(dt)              # snapshot of the state before the first step
        f1, f2 = self.cekf1, self.cekf2
        for _ in range(int(n_predict)):
            f1.predict(u_t, dt)
            if f2 is not None:
                f2.predict(u_t, dt)
        self._n_steps += int(n_predict)
        t_k = self.time_s
        if t_k >= self._next_switch_s:
            self._run_schedules(t_k)             # bias learning, CEKF2's rate noise
        z, valid = self._z, self._valid
        self.skipped = screen_measurements(z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new, z, valid)
        all_valid = bool(gps_new) and not any(self.skipped)      # every row of Z_k used
        sat = self._gyro_sat
        if sat and not z[3] * z[3] + z[4] * z[4] + z[5] * z[5] < sat * sat:
            for i in (3, 4, 5):
                if abs(z[i]) >= sat:            # clipped: not fused (NaN: already skipped)
                    z[i] = valid[i] = 0.0
                    all_valid = False
        self._fuse(t_k, z_mag, z_gyro, z_gps_pos, z_gps_vel, bool(gps_new), u_t, dt, int(n_predict), all_valid)

    def _step_paper(self, t_k, z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new, u_t, dt, n_predict, all_valid) -> None:
        """The paper's scheme (section 3.2, Fig. 3): the gyro detector on CEKF1, the switch to
        the warm CEKF2 when it declares."""
        f1, f2 = self.cekf1, self.cekf2
        z, valid = self._z, self._valid
        if f1.healthy:
            f1.linearize(z, valid, all_valid)
            self._gyro_detectors(t_k, z_gyro)
            f1.update()
        if f2 is not None and f2.healthy:
            f2.linearize(z, valid, all_valid)
            f2.update()
        if f2 is not None and self.active_mode == 1 and self.detector.fault_flag:
            self.active_mode = 2                 # hand over to the warm CEKF2
            self.handover_reason = 1
            self._hand_over()
        self._check_active(t_k)

    # ------------------------------------------------------------------ fault tolerance (per step)
    def _step_ft(self, t_k, z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new, u_t, dt, n_predict, all_valid) -> None:
        """Every-sensor monitoring, reconfiguration and recovery (docs/fault-tolerance.md)."""
        f1, f2 = self.cekf1, self.cekf2
        z, valid = self._z, self._valid
        self._k += 1
        k = self._k
        slot = k % self._ring_n
        self._zvr[slot] = self._zv
        self._ur[slot] = (u_t, dt, n_predict)
        if self.excluded:
            valid = valid * self._keep
            all_valid = False
        if f1.healthy:
            f1.linearize(z, valid, all_valid)
            if self._gyro_on:
                self._gyro_detectors(t_k, z_gyro)
        if f2 is not None and f2.healthy:
            f2.linearize(z, valid, all_valid)
        # ---- every other sensor's test on CEKF2's innovation (before the update): CEKF2
        # never uses the gyro, so a gyro fault cannot show in these tests, and the gyro
        # detector runs on CEKF1 as in the paper (CEKF1 alone without CEKF2)
        declared, cleared = [], []
        act, key = (f2, "B") if f2 is not None and f2.healthy else (f1, "A")
        mons = self.monitors
        if act.healthy:
            nu = act.nu.tolist()
            Sv = act.S.take(self._blk[key][0]).tolist()
            zz = (z_mag, z_gps_pos, z_gps_vel)
            for sname, mon, b, o, i, exc in self._plan[key]:
                if i and not gps_new:
                    continue
                nis = self._nis_single(act, sname) if exc else nis3_flat(Sv, b, nu, o)
                ev = mon.step(t_k, zz[i], nis)
                if ev:
                    (declared if ev > 0 else cleared).append(sname)
            gm = mons["gyro"]
            if gm.fault and key == "B":
                if gm.step(t_k, z_gyro, self._nis_single(f2, "gyro")) < 0:
                    cleared.append("gyro")
        if f1.healthy:
            f1.update()
        if f2 is not None and f2.healthy:
            f2.update()
        if self.detector.fault_flag and not mons["gyro"].fault and "gyro" not in cleared:
            self._declare_gyro()                 # the paper's switch to the warm CEKF2
        if declared:
            self._exclude(declared, t_k, z_mag, k, dt)     # exclude, roll back, replay without them
        if cleared:
            self._readmit(cleared, t_k)          # recovery: re-admit
        if not (self.active.healthy and self.active.update_ok):
            self._check_active(t_k)
        if k % self._snap_every == 0:
            # (the gyro's latch mons["gyro"].fault is set in the step of its declaration)
            if self._track_tg and self.active_mode == 1 and not mons["gyro"].fault and f2.healthy:
                j = self._lookback_snapshot()
                if j >= 0:
                    self._hand_torque_gain(j)     # CEKF2 follows CEKF1's gains, a look-back behind
            self._snapshot(k)
