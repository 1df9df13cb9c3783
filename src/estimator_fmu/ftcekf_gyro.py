"""FTCEKF's gyroscope: the gyro fault detector (and the passive monitor) on CEKF1's gyro
innovation and S (eq. (45), section 3.2.2), the name of the test that declared it, and the
monitor that re-admits a declared gyro (tested against CEKF2).
A part of :class:`estimator_fmu.ftcekf.FTCEKF` (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

from estimator_fmu.config import SensorTestConfig
from estimator_fmu.monitor import SensorMonitor

#: Gyro detector reason (detector.py) -> FAULT_TESTS name.
_GYRO_REASON_TEST = {"nis_upper": "nis_upper", "nis_lower": "nis_lower", "stuck": "stuck", "nan": "nonfinite",
                     "nis_undefined": "undefined", "likelihood": "likelihood"}


class GyroMixin:
    """The gyro's detector wiring and its re-admission monitor."""

    def _gyro_monitor(self, detector, ft, arm: float) -> SensorMonitor:
        """The gyro's re-admission monitor (FaultToleranceConfig.gyro_readmit_s)."""
        # the gyro's declaration is the detector's; this monitor only re-admits it (tests against CEKF2)
        # (plain chi-square quantiles: its NIS is against CEKF2, which the detector's
        # calibration on CEKF1 does not describe)
        gcfg = SensorTestConfig(window=detector.window, pfa_upper=detector.pfa_upper,
                                pfa_lower=detector.pfa_lower, stuck_count=detector.stuck_count,
                                persistence=detector.persistence, readmit_s=ft.gyro_readmit_s,
                                lsb=detector.lsb, noise_std=detector.noise_std, stuck_pfa=detector.stuck_pfa,
                                calibration_s=0.0, saturation=detector.saturation)
        return SensorMonitor("gyro", gcfg, arm)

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

    def _gyro_test(self) -> str:
        r = self.detector.reason.split(",")[0] if self.detector.reason else ""
        return _GYRO_REASON_TEST.get(r, r)
