"""FTCEKF's GPS: dead reckoning while GPS position (and velocity) are excluded, the process
noise of both filters inflated by FaultToleranceConfig.dr_q3 / dr_q4.
A part of :class:`estimator_fmu.ftcekf.FTCEKF` (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations


class GpsMixin:
    """The GPS's dead-reckoning process noise."""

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
