"""FTCEKF's leave-one-out isolation (recovery): a windowed test's declaration confirmed by
replays of the history without each candidate sensor, and the exclusion that follows a
declaration (:meth:`IsolationMixin._exclude`).  A part of :class:`estimator_fmu.ftcekf.FTCEKF`
(see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

import math

from estimator_fmu.ekf import CEKF
from estimator_fmu.measurement import CHANNEL_OFFSET
from estimator_fmu.monitor import FAULT_TESTS, TEST_CODE, nis3_flat
from estimator_fmu.ftcekf_sensors import _NON_GYRO, _WINDOW_CODES

#: A leave-one-out replay overrides a windowed declaration only if excluding another
#: sensor scores below this fraction of excluding the declared one (evidence, not noise).
ISOLATION_MARGIN = 0.8


class IsolationMixin:
    """Leave-one-out isolation and the exclusion of declared sensors."""

    def _exclude(self, declared: list, t_k: float, z_mag, k: int, dt: float) -> None:
        """The sensors ``declared`` at step ``k`` (time ``t_k``): the windowed tests' ones
        confirmed by :meth:`_isolate`, the last attitude sensor kept
        (FaultToleranceConfig.keep_last_attitude), the others excluded with a rollback and
        replay (:meth:`_reconfigure`)."""
        mons = self.monitors
        self._overridden = False
        soft = [s for s in declared if mons[s].test_code in _WINDOW_CODES]
        if soft:
            declared = [s for s in declared if s not in soft] + self._isolate(soft)
        declared = self._keep_last_attitude(declared, t_k, z_mag)     # the magnetometer's own check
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
