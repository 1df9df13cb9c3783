"""FTCEKF's state save/restore: :meth:`StateMixin.get_state`, a strict-JSON dict of the whole
internal state (the FMU state), and :meth:`StateMixin.set_state`, all or nothing.  The format
is that of STATE_VERSION 2.  A part of :class:`estimator_fmu.ftcekf.FTCEKF` (see
estimator_fmu.ftcekf_history)."""
from __future__ import annotations

import numpy as np

from estimator_fmu.ekf import _enc
from estimator_fmu.ftcekf_sensors import _NON_GYRO

STATE_VERSION = 2


class StateMixin:
    """Save and restore of the estimator's state."""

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
            self._need_ring = bool(self._ft)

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
            self._schedule()
            if self._q2_own and not self._ft:
                self.cekf2.set_process_noise(self.tuning.q_diag_cekf2(switched=q2_from is None))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"malformed estimator state: {exc!r}") from exc
        self.active_mode = mode
        self.skipped = skipped
