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
from dataclasses import replace

import numpy as np

from plant_fmu.dynamics import QuadrotorModel
from plant_fmu.params import QuadrotorParams, TABLE4
from sensors_fmu.models import MAG_FIELD_EARTH_UT
from estimator_fmu.config import (MONITORED_SENSORS, SCENARIOS, ConfigError, DetectorConfig,
                                  FaultToleranceConfig, FilterTuning, SensorTestConfig, resolve_profile_tests)
from estimator_fmu.detector import GyroFaultDetector
from estimator_fmu.ekf import CEKF, N_X, _enc
from estimator_fmu.measurement import (AXIS_NAMES, CEKF1_CHANNELS, CEKF2_CHANNELS, CHANNEL_OFFSET,
                                       MeasurementStack, screen_measurements)
from estimator_fmu.monitor import FAULT_TESTS, TEST_CODE, SensorMonitor, nis3_flat
from estimator_fmu.states import BLOCK_SIZES

STATE_VERSION = 2

#: Why the output was handed from one filter to another: index = the ``handover_reason`` FMU code.
HANDOVER_REASONS: tuple[str, ...] = ("none", "gyro_fault", "filter_nonfinite", "filter_update_failed",
                                     "gyro_readmitted")
#: Bit of each sensor in the ``active_sensors`` FMU output (sum of the sensors the output filter uses).
SENSOR_BITS: dict[str, int] = {s: 1 << i for i, s in enumerate(MONITORED_SENSORS)}
#: Gyro detector reason (detector.py) -> FAULT_TESTS name.
_GYRO_REASON_TEST = {"nis_upper": "nis_upper", "nis_lower": "nis_lower", "stuck": "stuck", "nan": "nonfinite",
                     "nis_undefined": "undefined", "likelihood": "likelihood"}
_NON_GYRO = ("mag", "gps_pos", "gps_vel")
#: A leave-one-out replay overrides a windowed declaration only if excluding another
#: sensor scores below this fraction of excluding the declared one (evidence, not noise).
ISOLATION_MARGIN = 0.8
#: codes of the windowed tests, whose declaration is confirmed by leave-one-out replays
_WINDOW_CODES = (TEST_CODE["nis_upper"], TEST_CODE["nis_lower"])
#: Augmented blocks held (zero gain, their P kept in S) until FilterTuning.bias_learning_start_s.
HELD_BLOCKS: tuple[str, ...] = ("gyro_bias", "gyro_scale", "mag_bias", "wind", "torque_gain", "gust", "force_gain")


class FTCEKF:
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
        self._n_steps = 0          # filter periods since the time base
        self._t_base_s = 0.0       # time base [s] (rebased when the period changes)
        self._dt_s: float | None = None
        self.active_mode = 1
        self.skipped: tuple[bool, ...] = (False,) * 12
        # bias states held until bias_learning_start_s (FilterTuning)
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
        self._init_fault_tolerance(fault_tolerance, detector, r, m_e)

    # ------------------------------------------------------------------ fault tolerance (set-up)
    def _init_fault_tolerance(self, ft, detector: DetectorConfig, r: dict, m_e) -> None:
        if ft is None:
            ft = FaultToleranceConfig()
        if not isinstance(ft, FaultToleranceConfig):
            raise ValueError(f"fault_tolerance must be a FaultToleranceConfig, got {type(ft).__name__}")
        ft = ft.resolved(detector.mode)
        ft = replace(ft, **{sn: resolve_profile_tests(getattr(ft, sn), sn, self.noise_profile) for sn in _NON_GYRO})
        self.fault_tolerance = ft
        self._ft = ft.enabled
        # CEKF2 follows CEKF1's torque gains before the gyro's declaration (FaultToleranceConfig)
        self._track_tg = bool(ft.enabled and ft.track_torque_gain and self.tuning.torque_gain_states
                              and self.cekf2 is not None)
        # the look-back also before the gyro's NIS left its healthy mean (FaultToleranceConfig)
        self._onset_lb = bool(ft.enabled and ft.gyro_onset_lookback and detector.mode == "nis")
        arm = detector.arming_delay_s
        self.monitors: dict[str, SensorMonitor] = {
            s: SensorMonitor(s, getattr(ft, s), arm) for s in _NON_GYRO}
        # the gyro's declaration is the detector's; this monitor only re-admits it (tests against CEKF2)
        # (plain chi-square quantiles: its NIS is against CEKF2, which the detector's
        # calibration on CEKF1 does not describe)
        gcfg = SensorTestConfig(window=detector.window, pfa_upper=detector.pfa_upper,
                                pfa_lower=detector.pfa_lower, stuck_count=detector.stuck_count,
                                persistence=detector.persistence, readmit_s=ft.gyro_readmit_s,
                                lsb=detector.lsb, noise_std=detector.noise_std, stuck_pfa=detector.stuck_pfa,
                                calibration_s=0.0, saturation=detector.saturation)
        self.monitors["gyro"] = SensorMonitor("gyro", gcfg, arm)
        self._enabled = {s: getattr(ft, s).enabled for s in _NON_GYRO}
        self._gyro_on = ft.gyro
        # one-sensor measurement stacks: the NIS of a sensor a filter does not use
        self._single = {s: MeasurementStack((s,), r, self.tuning.gyro_model, m_e, self.layout)
                        for s in MONITORED_SENSORS}
        # per sensor: h (3,), H (3, 12), H^T (a view of the same buffer) and R as a 3x3 diagonal
        self._single_buf = {}
        for s in MONITORED_SENSORS:
            H3 = self._single[s].new_jacobian()
            self._single_buf[s] = (np.zeros(3), H3, H3.T, np.diag(self._single[s].r_diag))
        self._HP3 = np.zeros((3, self.layout.n))
        self._S3 = np.zeros((3, 3))
        # flat indices into S of the upper triangle of each 3x3 sensor block, per filter
        self._blk = {}
        for key, f in (("A", self.cekf1), ("B", self.cekf2)):
            if f is None:
                continue
            m = f.stack.n_rows
            idx, offs = [], {}
            for sname in MONITORED_SENSORS:
                o = f.stack.offset.get(sname)
                if o is None:
                    continue
                offs[sname] = len(idx)
                idx += [(o + i) * m + (o + j) for i in range(3) for j in range(3)]
            self._blk[key] = (np.array(idx, dtype=np.intp), offs)
        self.excluded: frozenset = frozenset()     # excluded non-gyro sensors
        self._keep = np.ones(12)                   # 0.0 on the axes of excluded sensors
        self.handover_reason = 0
        self._scratch: CEKF | None = None           # leave-one-out replays (on demand)
        self.isolation_scores: dict = {}             # the last leave-one-out scores
        self.last_rollback_step: int | None = None   # step of the state the last exclusion rolled back to
        self.events: list[dict] = []               # {"event", "sensor", "time_s", "test"}
        self._k = 0                                # steps since the start (ring index)
        self._gyro_quiet_k = 0                     # last step with the gyro's window NIS healthy
        self._ring_n = 0                           # ring sizes (allocated at the first step)
        self._make_plan()

    def _make_plan(self) -> None:
        """Per filter, the tests to run each step: (sensor, monitor, offset of its block in
        the S entries taken, row offset in nu, index in (mag, gps_pos, gps_vel) (> 0: a GPS
        sensor, tested on new samples only), excluded from the filter?)."""
        self._plan = {}
        for key, f in (("A", self.cekf1), ("B", self.cekf2)):
            if f is None:
                continue
            boff = self._blk[key][1]
            self._plan[key] = tuple((s, self.monitors[s], boff[s], f.stack.offset[s], _NON_GYRO.index(s),
                                     s in self.excluded) for s in _NON_GYRO if self._enabled[s])

    def _alloc_history(self, dt: float, n: int | None = None) -> None:
        """Buffers for ``history_s`` at the first step's period ``dt`` [s] (kept when the
        period changes later), or for ``n`` steps (a restored state's)."""
        ft = self.fault_tolerance
        if n is None:
            n = max(2, int(math.ceil(ft.history_s / dt - 1e-9)))
        self._ring_n = n
        self._snap_every = ft.snapshot_every
        self._zvr = np.zeros((n, 24))
        self._zr = self._zvr[:, :12]
        self._vr = self._zvr[:, 12:]
        self._ur: list = [None] * n        # (u, dt, n_predict) of each stored step
        ns = n // ft.snapshot_every + 2
        self._snap_n = ns
        nb = self.cekf1.buffer.size
        self._snA = np.zeros((ns, nb))
        self._snB = np.zeros((ns, nb))
        self._snk = [-1] * ns              # step of each snapshot (-1: empty)
        self._snf: list = [None] * ns      # health flags of each snapshot
        self._snapshot(0)

    def _snapshot(self, k: int) -> None:
        j = (k // self.fault_tolerance.snapshot_every) % self._snap_n
        f1, f2 = self.cekf1, self.cekf2
        self._snA[j] = f1.buffer
        fl = [f1.healthy, f1.update_ok, True, True]
        if f2 is not None:
            self._snB[j] = f2.buffer
            fl[2], fl[3] = f2.healthy, f2.update_ok
        self._snk[j] = k
        self._snf[j] = fl

    def _snapshot_cekf2(self, k: int) -> None:
        """CEKF2's part of :meth:`_snapshot` (a replay of CEKF2 alone rewrites its history)."""
        j = (k // self.fault_tolerance.snapshot_every) % self._snap_n
        f2 = self.cekf2
        self._snB[j] = f2.buffer
        self._snf[j][2], self._snf[j][3] = f2.healthy, f2.update_ok

    def _set_hold(self, on: bool) -> None:
        for f in (self.cekf1, self.cekf2):
            if f is not None:
                f.learn_mask = self._hold_mask if on else None

    # ------------------------------------------------------------------ info
    @property
    def time_s(self) -> float:
        """Time t_k of the current estimate [s] (0 + n Ts from an integer counter)."""
        return self._t_base_s if self._dt_s is None else self._t_base_s + self._n_steps * self._dt_s

    @property
    def active(self) -> CEKF:
        """The filter whose estimate is output (CEKF1 or CEKF2)."""
        return self.cekf1 if self.active_mode == 1 else self.cekf2

    @property
    def x_hat(self) -> np.ndarray:
        """Active estimate, shape (12,) [rad, rad/s, m, m/s] (read-only view)."""
        return self._x_views[self.active_mode - 1]

    @property
    def sigma(self) -> np.ndarray:
        """sqrt(diag P) of the active filter's 12 paper states, shape (12,) [rad, rad/s, m, m/s]."""
        return self.active.sigma[:N_X]

    def augmented_estimate(self) -> dict:
        """The active filter's augmented states by block (estimator_fmu.states.BLOCKS):
        ``{block: (estimates, sigmas)}`` (3 each, 1 for drag) in the block's unit; empty for
        12 states."""
        f = self.active
        x, sd = f.x.tolist(), f.sigma.tolist()
        out = {}
        for b in self.layout.blocks():
            o, k = self.layout.offset(b), BLOCK_SIZES[b]
            out[b] = (x[o:o + k], sd[o:o + k])
        return out

    @property
    def fault_flag(self) -> bool:
        """Latched gyro fault declaration."""
        return self.detector.fault_flag

    @property
    def statistic(self) -> float:
        """Detector statistic (window mean NIS, or NL of eq. (47) in paper mode)."""
        return self.detector.statistic

    @property
    def detection_time_s(self) -> float | None:
        """Time at which the fault was declared [s], None if none."""
        return self.detector.detection_time_s

    @property
    def detection_known_s(self) -> float | None:
        """Time at which the estimator knew of the fault [s], None if none: here
        :attr:`detection_time_s` (a reading's verdict comes at the reading's time; on a delayed
        horizon it does not, estimator_fmu.delay)."""
        return self.detector.detection_time_s

    @property
    def skipped_names(self) -> tuple[str, ...]:
        """Input axes skipped at the last step for a non-finite reading (FMU names)."""
        return tuple(n for n, s in zip(AXIS_NAMES, self.skipped) if s)

    def sensor_fault(self, sensor: str) -> bool:
        """Whether ``sensor`` (one of MONITORED_SENSORS) is declared faulty now
        (latched until re-admission; the gyro's is the gyro detector's flag)."""
        if sensor == "gyro":
            return self.detector.fault_flag
        return self.monitors[sensor].fault

    def sensor_statistic(self, sensor: str) -> float:
        """Window mean of ``sensor``'s NIS (3 when healthy; NaN before the first sample).

        mag, gps_pos, gps_vel: on CEKF2 (CEKF1 without CEKF2), before the update, also
        while excluded (then against the filter that does not use it).  gyro: the gyro
        detector's statistic on CEKF1 (NL of eq. (47) in paper mode); while the gyro
        is declared and re-admission is on, its NIS against CEKF2.
        """
        if sensor == "gyro":
            gm = self.monitors["gyro"]
            if gm.fault and self._ft and self.fault_tolerance.gyro_readmit_s > 0.0 and self.cekf2 is not None:
                return gm.statistic
            return self.detector.statistic
        return self.monitors[sensor].statistic

    def sensor_test_code(self, sensor: str) -> int:
        """Code (monitor.FAULT_TESTS) of the test that declared ``sensor``'s current fault; 0 if none."""
        if sensor == "gyro":
            return TEST_CODE.get(self._gyro_test(), 0) if self.detector.fault_flag else 0
        return self.monitors[sensor].test_code

    def sensor_outputs(self) -> list:
        """(fault 0/1, statistic, test code) of every sensor of MONITORED_SENSORS, flat, in
        that order: :meth:`sensor_fault`, :meth:`sensor_statistic` (a non-finite one as
        0.0) and :meth:`sensor_test_code` in one call (the FMU publishes them every step)."""
        out = []
        mons = self.monitors
        for sn in MONITORED_SENSORS:
            if sn == "gyro":
                out += (int(self.detector.fault_flag), self.sensor_statistic(sn), self.sensor_test_code(sn))
            else:
                m = mons[sn]
                out += (int(m.fault), m.statistic, m.test_code)
        for i in range(1, len(out), 3):
            if not math.isfinite(out[i]):
                out[i] = 0.0
        return out

    @property
    def active_sensors(self) -> int:
        """Sum of SENSOR_BITS of the sensors the output filter uses (mag 1, gyro 2, gps_pos 4, gps_vel 8)."""
        bits = 0 if self.active_mode == 2 else SENSOR_BITS["gyro"]
        for sname in _NON_GYRO:
            if sname not in self.excluded:
                bits += SENSOR_BITS[sname]
        return bits

    @property
    def finite(self) -> bool:
        """False if the active filter's estimate has become non-finite."""
        return self.active.healthy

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
        f1, f2 = self.cekf1, self.cekf2
        if self._ft:
            if self._ring_n == 0:
                self._alloc_history(dt)          # snapshot of the state before the first step
        for _ in range(int(n_predict)):
            f1.predict(u_t, dt)
            if f2 is not None:
                f2.predict(u_t, dt)
        self._n_steps += int(n_predict)
        t_k = self.time_s
        if self._hold_until_s is not None and t_k >= self._hold_until_s:
            self._hold_until_s = None           # the bias states learn from now on
            self._set_hold(False)
        if self._q2_from_s is not None and t_k >= self._q2_from_s:
            self._q2_from_s = None              # CEKF2 has come in from X0: its own rate noise
            if self._ft:
                self._set_process_noise()
            else:
                self.cekf2.set_process_noise(self.tuning.q_diag_cekf2())

        z, valid = self._z, self._valid
        self.skipped = screen_measurements(z_mag, z_gyro, z_gps_pos, z_gps_vel, gps_new, z, valid)
        all_valid = bool(gps_new) and not any(self.skipped)      # every row of Z_k used
        sat = self._gyro_sat
        if sat and not z[3] * z[3] + z[4] * z[4] + z[5] * z[5] < sat * sat:
            for i in (3, 4, 5):
                if abs(z[i]) >= sat:            # clipped: not fused (NaN: already skipped)
                    z[i] = valid[i] = 0.0
                    all_valid = False
        if self._ft:
            self._step_ft(t_k, z_mag, z_gyro, z_gps_pos, z_gps_vel, bool(gps_new), u_t, dt, int(n_predict),
                          all_valid)
            return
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

    def _gyro_detectors(self, t_k: float, z_gyro) -> None:
        """The gyro detector (and the passive monitor) on CEKF1's gyro innovation and S
        (eq. (45)), after its linearization and before its update."""
        f1, g = self.cekf1, self._gyro
        nu_g, S_g = f1.nu.tolist()[g], f1.S[g, g].tolist()
        h_g = f1.h.tolist()[g] if self._need_h_gyro else None
        self.detector.step(t_k, z_gyro, nu_g, S_g, h_g)
        if self._onset_lb:
            det = self.detector
            cal = det.calibration
            # (NaN: not quiet); until its calibration has ended the healthy mean is not known,
            # and the look-back is the plain one
            if det.statistic <= det.healthy_mean or (cal is not None and not cal.done):
                self._gyro_quiet_k = self._k
        if self.monitor is not None:
            self.monitor.step(t_k, z_gyro, nu_g, S_g, h_g)      # passive: never switches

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
        # ---- gyro: the paper's switch to the warm CEKF2 (never touched by the gyro)
        if self.detector.fault_flag and not mons["gyro"].fault and "gyro" not in cleared:
            gm = mons["gyro"]
            gm.fault = True
            gm.restart_window()
            self._event("declared", "gyro", self.detector.detection_time_s, self._gyro_test())
            if f2 is not None and self.active_mode == 1:
                self.active_mode = 2
                self.handover_reason = 1
                self._hand_over()
        # ---- other sensors: exclude, roll back, replay without them
        self._overridden = False
        if declared:
            soft = [s for s in declared if mons[s].test_code in _WINDOW_CODES]
            if soft:
                declared = [s for s in declared if s not in soft] + self._isolate(soft)
            if (self.fault_tolerance.keep_last_attitude and "mag" in declared and mons["gyro"].fault
                    and mons["mag"].test_code in _WINDOW_CODES and self._mag_plausible(z_mag)):
                # the magnetometer is the last attitude sensor once the gyro is out: without it
                # the heading is unobservable and the tilt rests on the GPS alone; a windowed
                # test (a statistic) does not exclude one that still reads a field of the
                # Earth's strength (a dead one, zero or garbage, is excluded as before)
                mons["mag"].withdraw()
                declared = [s for s in declared if s != "mag"]
                self._event("kept", "mag", t_k, "last attitude sensor")
        if declared:
            for sname in declared:
                self._event("declared", sname, t_k, FAULT_TESTS[mons[sname].test_code])
            first = min(mons[s].first_fail_s for s in declared)
            back = max(mons[s].config.window + mons[s].config.stuck_count + 1 for s in declared)
            k_first = k - int(round((t_k - first) / dt))
            # a sensor named by the leave-one-out replays had smeared into the others for a
            # while: roll back as far as the history goes
            k_target = -1 if self._overridden else k_first - back
            self._reconfigure(self.excluded | frozenset(declared), k_target)
        # ---- recovery: re-admit, the filters that use the sensor restart from the active one
        for sname in cleared:
            self._event("cleared", sname, t_k, "")
            if sname == "gyro":
                f1.copy_from(f2)
                if self.layout.torque_gain:
                    # CEKF2 flew CEKF1's torque gains as known: CEKF1 learns them afresh
                    f1.set_block_variance("torque_gain", self.tuning.P0_torque_gain)
                self.detector.reset()
                self.active_mode = 1
                self.handover_reason = 4
            else:
                self.excluded = self.excluded - {sname}
                self._update_keep()
                other = f2 if self.active_mode == 1 else f1
                if other is not None:
                    other.copy_from(self.active)
        if not (self.active.healthy and self.active.update_ok):
            self._check_active(t_k)
        if k % self._snap_every == 0:
            # (the gyro's latch mons["gyro"].fault is set in the step of its declaration)
            if self._track_tg and self.active_mode == 1 and not mons["gyro"].fault and f2.healthy:
                j = self._lookback_snapshot()
                if j >= 0:
                    self._hand_torque_gain(j)     # CEKF2 follows CEKF1's gains, a look-back behind
            self._snapshot(k)

    def _lookback_snapshot(self) -> int:
        """Index of the newest snapshot with a healthy CEKF1 at least ``torque_gain_lookback_s``
        old (the every-sensor layer's history), from before the faulty readings the gyro
        detector needed (with ``gyro_onset_lookback`` also not after the last step at which
        the gyro's window NIS was at its healthy mean); -1 without that layer or before the
        first such snapshot."""
        if not (self._ft and self._ring_n and self._dt_s):
            return -1
        k_max = self._k - int(round(self.tuning.torque_gain_lookback_s / self._dt_s))
        if self._onset_lb:
            k_max = min(k_max, self._gyro_quiet_k)     # and before the gyro's NIS rose (a soft fault)
        best = -1
        for j, kj in enumerate(self._snk):
            if 0 <= kj <= k_max and self._snf[j][0] and (best < 0 or kj > self._snk[best]):
                best = j
        return best

    def _hand_over(self) -> None:
        """What CEKF2 takes from CEKF1 as the gyro is declared failed: with
        FaultToleranceConfig.handover_state, CEKF1's whole state from the look-back snapshot,
        replayed without the gyro (:meth:`_restart_cekf2`); else its torque gains."""
        f1, f2 = self.cekf1, self.cekf2
        if f2 is None or not f1.healthy:
            return
        j = self._lookback_snapshot()
        if j >= 0 and self.fault_tolerance.handover_state:
            self._restart_cekf2(j)
        else:
            self._hand_torque_gain(j)

    def _hand_torque_gain(self, j: int) -> None:
        """CEKF2 takes CEKF1's torque-gain states (FilterTuning.torque_gain_states): learned from
        the gyro, they are what CEKF2 cannot learn without it, and it flies them as known (no
        variance, FilterTuning.p0_cekf2).  From snapshot ``j`` (:meth:`_lookback_snapshot`),
        before the faulty readings reached them; CEKF1's current values when ``j`` < 0."""
        if self.layout.offset("torque_gain") is None:
            return
        self.cekf2.take_block("torque_gain", self.cekf1.buffer if j < 0 else self._snA[j], covariance=False)

    def _restart_cekf2(self, j: int) -> None:
        """CEKF2 restarts from CEKF1's x and P of snapshot ``j`` (the torque gains as known, their
        rows and columns of P zeroed, as :meth:`_hand_torque_gain`) and replays the stored steps
        since then with its own measurements (no gyro; the excluded sensors' rows masked), as
        :meth:`_reconfigure` replays, rewriting its snapshots of that stretch (a later rollback
        into it restores the restarted CEKF2); the other sensors' test windows restart."""
        f2 = self.cekf2
        src = self._snA[j]
        f2.buffer[:] = src
        f2.healthy, f2.update_ok = self._snf[j][0], self._snf[j][1]       # CEKF1's flags with its state
        if self.layout.offset("torque_gain") is not None:
            f2.take_block("torque_gain", src, covariance=False)
        self._replay(self._snk[j], [f2], self._snapshot_cekf2)
        for sname, m in self.monitors.items():
            if sname != "gyro":
                m.restart_window()

    def _mag_plausible(self, z_mag) -> bool:
        """The reading's norm is within 0.5 .. 1.5 x the Earth field's the filter assumes."""
        try:
            n2 = sum(float(v) * float(v) for v in z_mag)
        except (TypeError, ValueError):
            return False
        e2 = sum(v * v for v in self._m_e)
        return 0.25 * e2 <= n2 <= 2.25 * e2

    def _gyro_test(self) -> str:
        r = self.detector.reason.split(",")[0] if self.detector.reason else ""
        return _GYRO_REASON_TEST.get(r, r)

    def _event(self, event: str, sensor: str, t_s, test: str) -> None:
        self.events.append({"event": event, "sensor": sensor, "time_s": float(t_s), "test": test})

    def _nis_single(self, f: CEKF, sname: str) -> float:
        """NIS of ``sname``'s reading against filter ``f``, which does not use it (before its update)."""
        st = self._single[sname]
        h3, H3, H3t, R3 = self._single_buf[sname]
        st.evaluate(f.x, h3, H3)
        o = CHANNEL_OFFSET[sname]
        nu = (self._z[o:o + 3] - h3).tolist()
        S3 = self._S3
        np.dot(H3, f.P, self._HP3)
        np.dot(self._HP3, H3t, S3)
        S3 += R3
        return nis3_flat(S3.ravel().tolist(), 0, nu, 0)

    def _keep_mask(self) -> np.ndarray:
        """1.0 on the 12 measured axes, 0.0 on those of the excluded sensors."""
        keep = np.ones(12)
        for sname in self.excluded:
            o = CHANNEL_OFFSET[sname]
            keep[o:o + 3] = 0.0
        return keep

    def _update_keep(self) -> None:
        self._keep = self._keep_mask()
        self._make_plan()
        self._set_process_noise()

    def _set_process_noise(self) -> None:
        """Q of both filters: the tuning's, plus dead-reckoning noise while GPS is excluded."""
        ft = self.fault_tolerance
        q1 = self.tuning.q_diag()
        q2 = self.tuning.q_diag_cekf2(switched=self._q2_from_s is None)
        for f, q in ((self.cekf1, q1), (self.cekf2, q2)):
            if f is None:
                continue
            if "gps_pos" in self.excluded:
                q[6:9] += ft.dr_q3
                if "gps_vel" in self.excluded:
                    q[9:12] += ft.dr_q4
            f.set_process_noise(q)

    def _reconfigure(self, excluded: frozenset, k_target: int) -> None:
        """Exclude ``excluded``: roll both filters back to their stored state at or before
        step ``k_target`` (or the oldest one still replayable) and replay the stored
        readings without the excluded sensors, so no filter keeps what they gave."""
        self.excluded = excluded
        self._update_keep()
        k, n = self._k, self._ring_n
        cands = [(kk, j) for j, kk in enumerate(self._snk) if kk >= 0 and kk >= k - n + 1 and kk <= k]
        ok = [c for c in cands if c[0] <= k_target]
        ks, j = max(ok) if ok else min(cands)       # k_target < 0: the oldest
        self.last_rollback_step = ks
        f1, f2 = self.cekf1, self.cekf2
        fl = self._snf[j]
        filters = [f1] if f2 is None else [f1, f2]
        f1.buffer[:] = self._snA[j]
        f1.healthy, f1.update_ok = fl[0], fl[1]
        if f2 is not None:
            f2.buffer[:] = self._snB[j]
            f2.healthy, f2.update_ok = fl[2], fl[3]
        self._replay(ks, filters, self._snapshot)
        # the other sensors' windows were computed on the filters just replaced
        for sname, m in self.monitors.items():
            if sname == "gyro" or not m.fault or sname in excluded:
                m.restart_window()
        if not self.detector.fault_flag:
            self.detector.reset()

    def _replay(self, ks: int, filters: list, snapshot) -> None:
        """Run ``filters`` over the stored steps ks + 1 .. k with the stored readings, the
        excluded sensors' rows masked; ``snapshot(i)`` stores the states at the snapshot steps
        before k (what a later rollback into this stretch restores)."""
        k, n = self._k, self._ring_n
        keep, every = self._keep, self.fault_tolerance.snapshot_every
        for i in range(ks + 1, k + 1):
            slot = i % n
            u, dt, npred = self._ur[slot]
            vm = self._vr[slot] * keep
            zi = self._zr[slot]
            for f in filters:
                for _ in range(npred):
                    f.predict(u, dt)
                if f.healthy:
                    f.linearize(zi, vm, False)
                    f.update()
            if i % every == 0 and i < k:
                snapshot(i)

    def _isolate(self, soft: list) -> list:
        """Confirm a windowed-test declaration by leave-one-out replays (generalized observer
        scheme, evaluated on demand): from the oldest stored state, replay the history once
        per candidate sensor c on a scratch CEKF1 (gyro included) without c and score how
        consistent the remaining sensors are (max over them of their NIS sum / its chi-square
        threshold).  If excluding another candidate leaves a clearly more consistent filter
        (score below ISOLATION_MARGIN x the declared sensor's), that candidate is the faulty
        one (a slow fault that the filter absorbed smears into the other sensors'
        innovations before its own).  Returns the sensors to exclude.
        """
        cands = [c for c in _NON_GYRO if c not in self.excluded and self._enabled[c]]
        if len(cands) < 2:
            return soft
        k, n = self._k, self._ring_n
        snaps = [(kk, j) for j, kk in enumerate(self._snk) if kk >= 0 and k - n + 1 <= kk <= k]
        ks, j = min(snaps)
        if self._scratch is None:
            f1 = self.cekf1
            self._scratch = CEKF(self.model, f1.stack, f1.q_diag, f1.x, 1.0, f1.airframe, f1.gust_tau_s,
                                 f1.torque_gain_all_terms)
        f = self._scratch
        f.learn_mask = self.cekf1.learn_mask
        boff = self._blk["A"][1]
        idx = self._blk["A"][0]
        soff = f.stack.offset
        scores = {}
        for c in cands:
            f.buffer[:] = self._snA[j]
            f.healthy, f.update_ok = self._snf[j][0], self._snf[j][1]
            f.set_process_noise(self.cekf1.q_diag)
            keep = self._keep.copy()
            o = CHANNEL_OFFSET[c]
            keep[o:o + 3] = 0.0
            others = [s for s in cands if s != c]
            sums = dict.fromkeys(others, 0.0)
            counts = dict.fromkeys(others, 0)
            for i in range(ks + 1, k + 1):
                slot = i % n
                u, dt, npred = self._ur[slot]
                for _ in range(npred):
                    f.predict(u, dt)
                if not f.healthy:
                    break
                vm = self._vr[slot] * keep
                f.linearize(self._zr[slot], vm, False)
                nu, Sv = f.nu.tolist(), f.S.take(idx).tolist()
                for sname in others:
                    so = CHANNEL_OFFSET[sname]
                    if vm[so] == 0.0:           # not used at this step (no new GPS sample, skipped)
                        continue
                    v = nis3_flat(Sv, boff[sname], nu, soff[sname])
                    sums[sname] += v if v == v else math.inf
                    counts[sname] += 1
                f.update()
            sc = 0.0 if f.healthy else math.inf
            for sname in others:
                if counts[sname]:
                    sc = max(sc, sums[sname] / self.monitors[sname].sum_threshold(counts[sname]))
            scores[c] = sc
        self.isolation_scores = scores
        best = min(cands, key=lambda c: scores[c])
        if best in soft or not scores[best] < ISOLATION_MARGIN * min(scores[s] for s in soft):
            return soft
        for sname in soft:                      # the declaration was a smear: withdraw it
            self.monitors[sname].withdraw()
        m = self.monitors[best]
        m.declare(self.time_s, TEST_CODE["nis_upper"])
        self._overridden = True
        return [best]

    def _check_active(self, t_k: float) -> None:
        """A dying active filter is a fault: hand over to a healthy one, with the reason."""
        act = self.active
        if act.healthy and act.update_ok:
            return
        other = self.cekf2 if self.active_mode == 1 else self.cekf1
        if other is None or not (other.healthy and other.update_ok):
            return
        reason = 2 if not act.healthy else 3
        self.active_mode = 2 if self.active_mode == 1 else 1
        self.handover_reason = reason
        self._event("handover", "", t_k, HANDOVER_REASONS[reason])
        if not act.healthy:
            act.copy_from(other)                 # restart the dead filter from the healthy one

    # ------------------------------------------------------------------ state
    def _config_key(self) -> str:
        return repr((STATE_VERSION, self.tuning, self.detector.config, self.scenario, self.params, self._m_e,
                     None if self.monitor is None else self.monitor.config, self.fault_tolerance))

    def get_state(self) -> dict:
        """Complete internal state, strict-JSON serialisable.

        Both filters' x and P, the detector's window buffer, counters, latch and
        last readings, the mode, the time counter and the last skip flags, plus a
        key of the configuration that :meth:`set_state` checks.
        """
        return {
            "version": STATE_VERSION,
            "config": self._config_key(),
            "cekf1": self.cekf1.get_state(),
            "cekf2": None if self.cekf2 is None else self.cekf2.get_state(),
            "detector": self.detector.get_state(),
            "monitor": None if self.monitor is None else self.monitor.get_state(),
            "n_steps": self._n_steps,
            "t_base_s": self._t_base_s,
            "dt_s": self._dt_s,
            "active_mode": self.active_mode,
            "skipped": list(self.skipped),
            "ft": self._ft_state(),
            "hold_until_s": self._hold_until_s,
            "q2_from_s": self._q2_from_s,
        }

    def _ft_state(self) -> dict:
        d = {"monitors": {s: m.get_state() for s, m in self.monitors.items()},
             "excluded": sorted(self.excluded), "handover_reason": self.handover_reason,
             "events": [dict(e) for e in self.events], "k": self._k, "quiet_k": self._gyro_quiet_k, "rollback": self.last_rollback_step, "ring_n": self._ring_n,
             "q1": self.cekf1.q_diag.tolist(),
             "q2": None if self.cekf2 is None else self.cekf2.q_diag.tolist()}
        if self._ring_n:
            d.update(zr=self._zr.tolist(), vr=self._vr.tolist(),
                     ur=[None if r is None else [list(r[0]), r[1], r[2]] for r in self._ur],
                     snA=[[_enc(v) for v in row] for row in self._snA.tolist()],
                     snB=[[_enc(v) for v in row] for row in self._snB.tolist()],
                     snk=list(self._snk), snf=[None if f is None else list(f) for f in self._snf])
        return d

    def _set_ft_state(self, d: dict) -> None:
        for s, m in self.monitors.items():
            m.set_state(d["monitors"][s])
        self.excluded = frozenset(d["excluded"])
        if not self.excluded <= set(_NON_GYRO):
            raise ValueError(f"estimator state: excluded sensors {sorted(self.excluded)} invalid")
        self.handover_reason = int(d["handover_reason"])
        self.events = [dict(e) for e in d["events"]]
        self._k = int(d["k"])
        self._gyro_quiet_k = int(d.get("quiet_k", 0))
        self.last_rollback_step = d["rollback"]
        self._keep = self._keep_mask()
        self._make_plan()
        self.cekf1.set_process_noise(d["q1"])
        if self.cekf2 is not None:
            self.cekf2.set_process_noise(d["q2"])
        n = int(d["ring_n"])
        if n and self._dt_s is None:
            raise ValueError("estimator state: a history without a step size")
        if n:
            if n < 2:
                raise ValueError(f"estimator state: history of {n} steps, at least 2 expected")
            # the ring was sized at the first step's period: take the saved size, which a
            # later change of the period does not alter
            self._alloc_history(self._dt_s, n)
            self._zr[...] = np.array(d["zr"], dtype=float)
            self._vr[...] = np.array(d["vr"], dtype=float)
            self._ur = [None if r is None else (tuple(float(v) for v in r[0]), float(r[1]), int(r[2]))
                        for r in d["ur"]]
            self._snA[...] = np.array([[float(v) for v in row] for row in d["snA"]])
            self._snB[...] = np.array([[float(v) for v in row] for row in d["snB"]])
            self._snk = [int(v) for v in d["snk"]]
            self._snf = [None if f is None else [bool(v) for v in f] for f in d["snf"]]
        else:
            self._ring_n = 0

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`'s result on an FTCEKF built with the same configuration,
        all or nothing: on an error the estimator is left as it was.

        Raises
        ------
        ValueError
            If the configuration key, version or any entry does not match.
        """
        before = self.get_state()
        try:
            self._set_state(state)
        except Exception:
            # the filters, the detector and the monitors are restored one after another: put back
            # what a bad later part would leave half overwritten
            self._set_state(before)
            raise

    def _set_state(self, state: dict) -> None:
        try:
            if state["version"] != STATE_VERSION or state["config"] != self._config_key():
                raise ValueError("estimator state was saved by an FTCEKF with another configuration")
            if (state["cekf2"] is None) != (self.cekf2 is None):
                raise ValueError("estimator state: CEKF2 presence does not match the scenario")
            mode = int(state["active_mode"])
            if mode not in (1, 2) or (mode == 2 and self.cekf2 is None):
                raise ValueError(f"estimator state: active_mode {mode} invalid for scenario {self.scenario}")
            skipped = tuple(bool(v) for v in state["skipped"])
            if len(skipped) != 12:
                raise ValueError("estimator state: skipped must have 12 flags")
            self.cekf1.set_state(state["cekf1"])
            if self.cekf2 is not None:
                self.cekf2.set_state(state["cekf2"])
            self.detector.set_state(state["detector"])
            if self.monitor is not None:
                self.monitor.set_state(state["monitor"])
            self._n_steps = int(state["n_steps"])
            self._t_base_s = float(state["t_base_s"])
            self._dt_s = None if state["dt_s"] is None else float(state["dt_s"])
            self._set_ft_state(state["ft"])
            hold = state.get("hold_until_s")
            if hold is not None and self._hold_mask is None:
                raise ValueError("estimator state: bias states held, but this estimator has none")
            self._hold_until_s = None if hold is None else float(hold)
            if self._hold_mask is not None:
                self._set_hold(hold is not None)
            q2_from = state.get("q2_from_s")
            if q2_from is not None and not self._q2_own:
                raise ValueError("estimator state: CEKF2's own rate noise (Q2_cekf2) still to switch in, which "
                                 "this estimator has not")
            self._q2_from_s = None if q2_from is None else float(q2_from)
            if self._q2_own and not self._ft:
                self.cekf2.set_process_noise(self.tuning.q_diag_cekf2(switched=q2_from is None))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed estimator state: {exc!r}") from exc
        self.active_mode = mode
        self.skipped = skipped
