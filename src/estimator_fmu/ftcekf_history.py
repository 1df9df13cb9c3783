"""FTCEKF's history and replay (recovery, docs/fault-tolerance.md): the ring of readings
and inputs, the filters' snapshots, the look-back snapshot of the hand-over, the rollback
that excludes a sensor and the replay of the stored steps without it.

:class:`HistoryMixin` is a part of :class:`estimator_fmu.ftcekf.FTCEKF` (one estimator, its
concerns one module each, as ArduPilot's NavEKF3 core spreads one class over a file per
fusion concern): its methods work on the estimator's own attributes.
"""
from __future__ import annotations

import math

import numpy as np


class HistoryMixin:
    """Ring buffers of the readings, inputs and filter snapshots; rollback and replay."""

    def _alloc_history(self, dt: float, n: int | None = None) -> None:
        """Buffers for ``history_s`` at the first step's period ``dt`` [s] (kept when the
        period changes later), or for ``n`` steps (a restored state's)."""
        ft = self.fault_tolerance
        if n is None:
            n = max(2, int(math.ceil(ft.history_s / dt - 1e-9)))
        self._ring_n = n
        self._need_ring = False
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
