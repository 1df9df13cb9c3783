"""The airframe effects in the CEKF's process model (plant_fmu.airframe: rotor drag, inflow,
translational lift, motor lag; the wind and gust states the drag sees): the prediction on the
true plant's airframe code and its analytic Jacobian, and the state-only propagation of the
delayed-fusion output.  Their index arrays are built once at construction
(:meth:`AirframeProcessMixin._init_airframe`).

A part of :class:`estimator_fmu.ekf.CEKF` (one filter, its concerns one module each, as
ArduPilot's NavEKF3 core spreads one class over a file per fusion concern): its methods work
on the filter's own preallocated arrays, the same floating-point operations in the same order.
"""
from __future__ import annotations

import numpy as np

from plant_fmu.airframe import AF_JAC_COLS, AF_JAC_ROWS, AirframeRates, airframe_rk4
from estimator_fmu.ekf_common import _STILL_AIR


class AirframeProcessMixin:
    """The airframe's process model, the motor lag's applied input and the propagation."""

    def _init_airframe(self, model, airframe, n: int) -> None:
        """The airframe's step and the Phi entries it puts (built once)."""
        #: the process model's airframe effects (plant_fmu.airframe; none by default: eqs. (1)-(4))
        self.airframe = airframe
        self._aero = None
        if airframe.active:
            if self._drag is not None and (airframe.rotor_drag_kd > 0.0 or airframe.inflow_kz > 0.0
                                           or airframe.rotor_radius_m > 0.0):
                raise ValueError("airframe: the drag state and an airframe with rotor drag in the process "
                                 "model both model the drag; use one")
            self._aero = AirframeRates(model, airframe)
            af_flat = [i * n + j for i in AF_JAC_ROWS for j in AF_JAC_COLS]
            jac = self._phi_flat.tolist()
            w = self._wind
            # the wind columns: df/dw = -df/dv in the rows that depend on the air velocity
            wind_flat = [] if w is None else [i * n + w + j for i in AF_JAC_ROWS for j in (0, 1)]
            g = self._gust
            gust_flat = [] if g is None else [i * n + g + j for i in AF_JAC_ROWS for j in (0, 1)]
            union = sorted(set(jac) | set(af_flat) | set(wind_flat) | set(gust_flat))
            self._afu_flat = np.array(union, dtype=np.intp)     # every Phi entry the airframe step puts
            self._afu_jac = np.array([union.index(i) for i in jac], dtype=np.intp)
            self._afu_af = np.array([union.index(i) for i in af_flat], dtype=np.intp)
            self._afu_wind = np.array([union.index(i) for i in wind_flat], dtype=np.intp)
            self._afu_gust = np.array([union.index(i) for i in gust_flat], dtype=np.intp)
            # the paper's drag a9, a10 (eq. (4)) in df/dv: their share of the wind columns (rows 9, 10)
            c = model.params.coefficients()
            self._wind_const = np.zeros(10)
            self._wind_const[4], self._wind_const[7] = c[8], c[9]
        elif self._wind is not None:
            raise ValueError("airframe: the wind states need rotor drag in the process model")

    def _predict_airframe(self, s: list, u: tuple, ob: float, dt_s: float) -> tuple:
        """eqs. (36), (38) with the airframe effects in the process model: the plant's own
        airframe step (:func:`plant_fmu.airframe.airframe_rk4`, one RK4 step, in still air or
        in the wind states' wind) and Phi = I + Ts df/dX with the airframe's analytic terms
        (:meth:`plant_fmu.airframe.AirframeRates.jacobian_terms`).

        With a motor lag the input over the step is the lagged one, from the applied input
        at the step's start (:attr:`u_applied`; the first command, as the plant's motors
        start) towards the command ``u``; Phi is taken at the applied input."""
        u0 = u
        if self._lag:
            ua = self._xP[-5:].tolist()
            if ua[4] == 1.0:
                u0 = (ua[0], ua[1], ua[2], ua[3])
                ob = self.model.omega_bar(*u0)
        wind = _STILL_AIR
        sa = s
        if self._wind is not None:
            wx, wy = self._x.item(self._wind), self._x.item(self._wind + 1)
            if self._gust is not None:
                wx += self._x.item(self._gust)
                wy += self._x.item(self._gust + 1)
            wind = (wx, wy, 0.0)
            sa = list(s)                                 # the air velocity xi - w: what the drag sees
            sa[9] -= wx
            sa[10] -= wy
        g, extra = self._aero.jacobian_terms(sa, u0)
        vals = self._afu_const.copy()
        vals[self._afu_jac] += self.model.jacobian_entries(s[0], s[1], s[2], s[3], s[4], s[5], u0[0] * g, ob,
                                                           dt_s, 1.0)
        vals[self._afu_af] += dt_s * extra
        if self._wind is not None:
            # df/dw = -df/dv (velocity columns 9, 10 of the airframe terms, plus a9, a10)
            vals[self._afu_wind] -= dt_s * (extra.reshape(5, 6)[:, 3:5].ravel() + self._wind_const)
            if self._gust is not None:
                vals[self._afu_gust] = vals[self._afu_wind]      # the air velocity sees w + g alike
        self._Phi.put(self._afu_flat, vals)
        s, u_end = airframe_rk4(self._aero, tuple(s), u, u0, dt_s, 1, wind)
        if self._gust is not None:      # (gusts need the wind states, which need this airframe path)
            gi = self._gust
            self._x[gi:gi + 2] *= self._gust_decay
        if self._lag:
            self._xP[-5:] = u_end + (1.0,)
        return s


    @property
    def u_applied(self) -> tuple | None:
        """The process model's applied input (u1..u4) [N, N, N, N.m] after its motor lag, None
        before the first prediction or without a motor lag (the command is then applied)."""
        if not self._lag or self._xP[-1] != 1.0:
            return None
        return tuple(self._ua.tolist())

    def propagate(self, s, inputs, dt_s: float, after_step=None) -> list:
        """The state ``s`` (12,) pushed through the process model over ``inputs`` (each held
        for ``dt_s`` [s]), from this filter's applied input; no covariance, nothing of the
        filter changes (the delayed-fusion output, estimator_fmu.delay).  ``after_step(i, s)``,
        if given, is called after the i-th step with the state (a list of 12) and returns the
        state to go on from (the output corrector's readings)."""
        s = list(s)
        k = None if self._kf is None else self._x.item(self._kf)
        if self._aero is None:
            for i, u in enumerate(inputs):
                s1 = list(self.model.rk4_tuple(s, u, dt_s, 1))
                if k is not None:
                    self._add_force_gain(k, s, s1, dt_s)
                s = s1 if after_step is None else after_step(i, s1)
            return list(s)
        ua = self.u_applied
        wind = _STILL_AIR if self._wind is None else (self._x.item(self._wind), self._x.item(self._wind + 1), 0.0)
        if self._gust is not None:       # the gust held over the (latency-long) horizon
            wind = (wind[0] + self._x.item(self._gust), wind[1] + self._x.item(self._gust + 1), 0.0)
        for i, u in enumerate(inputs):
            s1, ua = airframe_rk4(self._aero, tuple(s), u, u if ua is None else ua, dt_s, 1, wind)
            s1 = list(s1)
            if k is not None:
                self._add_force_gain(k, s, s1, dt_s)
            s = s1 if after_step is None else after_step(i, s1)
        return list(s)
