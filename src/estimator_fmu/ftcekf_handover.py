"""FTCEKF's hand-over between its filters (recovery): what CEKF2 takes from CEKF1 when the
gyro is declared (the policy chosen once at construction: the paper's warm switch, CEKF1's
torque gains, or CEKF1's whole state replayed without the gyro), CEKF2 following CEKF1's
gains before it, the re-admission of a sensor and the switch away from a dying filter.
A part of :class:`estimator_fmu.ftcekf.FTCEKF` (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

#: Why the output was handed from one filter to another: index = the ``handover_reason`` FMU code.
HANDOVER_REASONS: tuple[str, ...] = ("none", "gyro_fault", "filter_nonfinite", "filter_update_failed",
                                     "gyro_readmitted")


class HandoverMixin:
    """Hand-over policies, re-admission and the switch away from a dying filter."""

    def _init_handover(self) -> None:
        """Choose the hand-over policy once (FaultToleranceConfig.handover_state): with the
        layer's history, CEKF1's state from the look-back snapshot (:meth:`_hand_over_state`);
        else its torque gains (:meth:`_hand_over_gains`, nothing without torque-gain states:
        the paper's switch to the warm CEKF2)."""
        self._hand_over = (self._hand_over_state if self._ft and self.fault_tolerance.handover_state
                           else self._hand_over_gains)

    def _hand_over_state(self) -> None:
        """What CEKF2 takes from CEKF1 as the gyro is declared failed, with
        FaultToleranceConfig.handover_state: CEKF1's whole state from the look-back snapshot,
        replayed without the gyro (:meth:`_restart_cekf2`); before the first such snapshot its
        torque gains."""
        f1, f2 = self.cekf1, self.cekf2
        if f2 is None or not f1.healthy:
            return
        j = self._lookback_snapshot()
        if j >= 0:
            self._restart_cekf2(j)
        else:
            self._hand_torque_gain(j)

    def _hand_over_gains(self) -> None:
        """What CEKF2 takes from CEKF1 as the gyro is declared failed: its torque gains from
        the look-back snapshot (:meth:`_hand_torque_gain`)."""
        f1, f2 = self.cekf1, self.cekf2
        if f2 is None or not f1.healthy:
            return
        self._hand_torque_gain(self._lookback_snapshot())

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

    def _declare_gyro(self) -> None:
        """The gyro detector has declared: latch the gyro's monitor (it re-admits), and the
        paper's switch to the warm CEKF2 (never touched by the gyro)."""
        gm = self.monitors["gyro"]
        gm.fault = True
        gm.restart_window()
        self._event("declared", "gyro", self.detector.detection_time_s, self._gyro_test())
        if self.cekf2 is not None and self.active_mode == 1:
            self.active_mode = 2
            self.handover_reason = 1
            self._hand_over()

    def _readmit(self, cleared: list, t_k: float) -> None:
        """Re-admit the sensors ``cleared``: the filters that use the sensor restart from the
        active one (the gyro: CEKF1 from CEKF2, the output back to CEKF1)."""
        f1, f2 = self.cekf1, self.cekf2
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
