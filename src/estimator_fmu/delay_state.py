"""Save and restore of the delayed-fusion estimator (:class:`estimator_fmu.delay.DelayedFusion`):
its core's state, the buffered readings and inputs, the output, the arrival watch and the
output corrector's gain.  A part of DelayedFusion (see estimator_fmu.ftcekf_history)."""
from __future__ import annotations

import math

import numpy as np


class DelayedStateMixin:
    """DelayedFusion.get_state / set_state."""

    def get_state(self) -> dict:
        enc = (lambda v: v if math.isfinite(v) else repr(v))
        return {"core": self.core.get_state(), "n": self._n, "dt_s": self._dt_s,
                "latency": [self.latency_imu_steps, self.latency_gps_steps],
                "imu": [[[enc(float(v)) for v in zm], [enc(float(v)) for v in zg]] for zm, zg in self._imu],
                "gps": [[[enc(float(v)) for v in zp], [enc(float(v)) for v in zv], new]
                        for zp, zv, new in self._gps],
                "u": [list(uk) for uk in self._u], "x_out": [enc(float(v)) for v in self._x_out],
                "skipped": list(self.skipped_names), "known": list(self._known), "core_known": self._core_known_s,
                "watch": {"last": [enc(v) for v in self._w_last], "run": list(self._w_run),
                          "consec": self._w_consec, "early": None if self._early is None else list(self._early),
                          "events": [dict(e) for e in self._w_events]},
                "gain_T": None if self._gain_T is None else [[enc(float(v)) for v in row] for row in self._gain_T],
                "gain_mode": self._gain_mode, "gain_gps": self._gain_gps}

    def set_state(self, s: dict) -> None:
        """Restore a :meth:`get_state` dict, all or nothing: a dict that cannot be read raises
        ValueError naming the field, and leaves this estimator as it was."""
        if list(s.get("latency", [])) != [self.latency_imu_steps, self.latency_gps_steps]:
            raise ValueError(f"delayed-fusion state: latencies {s.get('latency')!r} [steps], this estimator has "
                             f"{[self.latency_imu_steps, self.latency_gps_steps]!r}")
        field = "?"
        try:                                           # decode every field before changing anything
            field = "n"
            n = int(s["n"])
            field = "dt_s"
            dt_s = None if s["dt_s"] is None else float(s["dt_s"])
            field = "imu"
            imu = [(tuple(float(v) for v in zm), tuple(float(v) for v in zg)) for zm, zg in s["imu"]]
            field = "gps"
            gps = [(tuple(float(v) for v in zp), tuple(float(v) for v in zv), bool(new)) for zp, zv, new in s["gps"]]
            field = "u"
            u = [tuple(float(v) for v in uk) for uk in s["u"]]
            field = "x_out"
            x_out = np.array([float(v) for v in s["x_out"]])
            if x_out.shape != self._x_out.shape:
                raise ValueError(f"{x_out.size} values, expected {self._x_out.size}")
            field = "skipped"
            skipped = tuple(str(v) for v in s["skipped"])
            field = "known"
            known = [float(v) for v in s["known"]]
            field = "core_known"
            core_known = None if s["core_known"] is None else float(s["core_known"])
            field = "watch"
            w = s["watch"]
            w_last = [float(v) for v in w["last"]]
            w_run = [int(v) for v in w["run"]]
            if len(w_last) != 3 or len(w_run) != 3:
                raise ValueError("last and run need 3 values each")
            w_consec = int(w["consec"])
            early = None if w["early"] is None else (float(w["early"][0]), float(w["early"][1]))
            w_events = [dict(e) for e in w["events"]]
            field = "gain_T"
            g = s.get("gain_T")
            gain_T = None if g is None else np.array([[float(v) for v in row] for row in g])
            field = "gain_mode"
            gain_mode = int(s.get("gain_mode", 0))
            gain_gps = bool(s.get("gain_gps", False))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ValueError(f"delayed-fusion state: field {field!r} cannot be read ({type(e).__name__}: {e}); "
                             "nothing was changed") from e
        self.core.set_state(s["core"])                 # all or nothing itself (FTCEKF.set_state)
        self._n, self._dt_s = n, dt_s
        self._imu.clear()
        self._imu.extend(imu)
        self._gps.clear()
        self._gps.extend(gps)
        self._u.clear()
        self._u.extend(u)
        self._x_out[:] = x_out
        self.skipped_names = skipped
        self._known, self._core_known_s = known, core_known
        self._w_last, self._w_run, self._w_consec = w_last, w_run, w_consec
        self._early, self._w_events = early, w_events
        self._gain_T, self._gain_mode, self._gain_gps = gain_T, gain_mode, gain_gps
