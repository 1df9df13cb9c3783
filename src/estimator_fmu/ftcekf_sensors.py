"""FTCEKF's per-sensor test wiring: the monitors of every sensor, the fault tests of the
magnetometer, GPS position and GPS velocity on the active filter's innovation (the plan of the
tests each step, the NIS of a sensor a filter does not use) and the axes of the excluded
sensors; what is one sensor's own is in its module (ftcekf_gyro, ftcekf_mag, ftcekf_gps).  A part of :class:`estimator_fmu.ftcekf.FTCEKF` (see
estimator_fmu.ftcekf_history)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from estimator_fmu.config import MONITORED_SENSORS, DetectorConfig, FaultToleranceConfig, resolve_profile_tests
from estimator_fmu.ekf import CEKF
from estimator_fmu.measurement import CHANNEL_OFFSET, MeasurementStack
from estimator_fmu.monitor import TEST_CODE, SensorMonitor, nis3_flat

_NON_GYRO = ("mag", "gps_pos", "gps_vel")
#: codes of the windowed tests, whose declaration is confirmed by leave-one-out replays
_WINDOW_CODES = (TEST_CODE["nis_upper"], TEST_CODE["nis_lower"])


class SensorTestsMixin:
    """Set-up and wiring of every sensor's test."""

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
        self.monitors["gyro"] = self._gyro_monitor(detector, ft, arm)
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
