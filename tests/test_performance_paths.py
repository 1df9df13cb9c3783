"""The fast paths of issue 9 give exactly what the straightforward forms give.

* the unrolled RK4 of the plant model vs its textbook form on ``_rates``;
* the Jacobian's fixed sparsity (JAC_ROWS/JAC_COLS) and the scaled entries the
  filter puts into Phi = I + Ts df/dX, vs the dense construction;
* the detector thresholds from scipy.special vs scipy.stats.chi2;
* the screening fast path vs the general loop;
* ProjectSlave's cached batched get/set vs pythonfmu's generic loops (values,
  list return type, type errors, fallback for variables that are not plain
  attributes).
"""
import math

import numpy as np
import pytest
from pythonfmu.fmi2slave import Fmi2Slave
from pythonfmu.variables import Boolean, Integer, Real, String

from estimator_fmu.config import DetectorConfig
from estimator_fmu.detector import GyroFaultDetector
from estimator_fmu.measurement import screen_measurements
from fmi_support.slave_base import ProjectSlave
from plant_fmu.dynamics import JAC_COLS, JAC_CONST_COLS, JAC_CONST_ROWS, JAC_ROWS, QuadrotorModel


def _states(n, seed):
    rng = np.random.default_rng(seed)
    for i in range(n):
        x = tuple((rng.normal(size=12) * [0.5, 0.5, 3, 2, 2, 2, 10, 10, 10, 3, 3, 3]).tolist())
        u = tuple((rng.normal(size=4) * [1, 0.1, 0.1, 0.01] + [4.76, 0, 0, 0]).tolist())
        w = tuple(rng.normal(size=3).tolist()) if i % 2 else (0.0, 0.0, 0.0)
        yield x, u, w


def test_unrolled_rk4_is_bit_identical_to_textbook_form():
    m = QuadrotorModel()
    for i, (x, u, w) in enumerate(_states(300, 1)):
        n = 1 + i % 4
        assert m.rk4_tuple(x, u, 0.01, n, w) == m.rk4_reference(x, u, 0.01, n, w)


def test_omega_bar_cache_returns_the_value_for_the_current_input():
    m, ref = QuadrotorModel(), QuadrotorModel()
    for _, u, _ in _states(50, 2):
        for uu in (u, (u[0] * 1.01,) + u[1:], u):
            ref._ob_u = ()                           # defeat the cache of the reference
            assert m.omega_bar(*uu) == ref.omega_bar(*uu)


def test_jacobian_sparsity_and_phi_entries():
    m = QuadrotorModel()
    mask = np.zeros((12, 12), bool)
    mask[JAC_ROWS, JAC_COLS] = True
    mask[JAC_CONST_ROWS, JAC_CONST_COLS] = True
    assert len(set(zip(JAC_ROWS, JAC_COLS)) | set(zip(JAC_CONST_ROWS, JAC_CONST_COLS))) == 17 + 9
    ts = 0.01
    for x, u, _ in _states(50, 3):
        J = m.jacobian(np.array(x), np.array(u))
        assert np.all(J[~mask] == 0.0)                 # nothing outside the declared pattern
        phi_dense = J * ts + np.eye(12)               # eq. (38) as written
        ob = m.omega_bar(*u)
        ent = m.jacobian_entries(*x[:6], u[0], ob, ts, 1.0)
        assert np.array_equal(np.array(ent), phi_dense[JAC_ROWS, JAC_COLS])   # bit-identical
        const = np.array(m.jacobian_constants()) * ts + np.eye(12)[JAC_CONST_ROWS, JAC_CONST_COLS]
        assert np.array_equal(const, phi_dense[JAC_CONST_ROWS, JAC_CONST_COLS])


@pytest.mark.parametrize("pfa_upper, pfa_lower, window", [(1e-4, 1e-4, 50), (1e-6, 0.0, 10), (0.01, 0.2, 1)])
def test_detector_thresholds_equal_scipy_stats(pfa_upper, pfa_lower, window):
    chi2 = pytest.importorskip("scipy.stats").chi2
    d = GyroFaultDetector(DetectorConfig(pfa_upper=pfa_upper, pfa_lower=pfa_lower, window=window))
    assert d.upper_threshold == float(chi2.isf(pfa_upper, 3 * window))
    if pfa_lower > 0.0:
        assert d.lower_threshold == float(chi2.ppf(pfa_lower, 3 * window))
    else:
        assert d.lower_threshold == -math.inf


@pytest.mark.parametrize("gps_new", [True, False])
def test_screen_fast_path_equals_general_loop(gps_new):
    rng = np.random.default_rng(5)
    n = 12 if gps_new else 6
    for k in range(50):
        vals = rng.normal(size=12).tolist()
        if k % 2:
            vals[0] = vals[1] = 1e308          # finite, but their sum overflows: the general loop runs
        z, valid = np.full(12, 7.0), np.full(12, 7.0)
        skipped = screen_measurements(vals[0:3], vals[3:6], vals[6:9], vals[9:12], gps_new, z, valid)
        assert skipped == (False,) * 12
        np.testing.assert_array_equal(valid, [1.0] * n + [0.0] * (12 - n))
        np.testing.assert_array_equal(z[:n], vals[:n])
        assert np.all(z[n:] == 0.0)


# ----------------------------------------------------------------------------- batched get/set
class _Probe(ProjectSlave):
    description = "probe"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.real("a", "input", description="a", start=1.5)
        self.real("b", "output", description="b", start=2)       # declared from an int
        self.integer("n", "parameter", description="n", start=3)
        self.boolean("f", "output", description="f", start=True)
        self.string("s", "parameter", description="s", start="x")
        self.real("c", "output", description="c", start=-1.0)

    def on_step(self, t_s, h_s):
        return True


def _vr(s, name):
    return next(vr for vr, v in s.vars.items() if v.name == name)


def test_batched_get_set_equal_pythonfmu_generic():
    s, g = _Probe(instance_name="p"), _Probe(instance_name="g")
    reals = [_vr(s, n) for n in ("a", "b", "c")]
    for vrs in (reals, reals[::-1], reals[:1], []):
        out = s.get_real(list(vrs))
        assert type(out) is list and out == Fmi2Slave.get_real(g, list(vrs))
        assert all(type(v) is float for v in out)
        s.set_real(list(vrs), [0.25 * (i + 1) for i in range(len(vrs))])
        Fmi2Slave.set_real(g, list(vrs), [0.25 * (i + 1) for i in range(len(vrs))])
        assert s.get_real(list(reals)) == Fmi2Slave.get_real(g, list(reals))
    assert s.get_integer([_vr(s, "n")]) == [3]
    s.set_integer([_vr(s, "n")], [7])
    assert s.n == 7 and s.get_integer([_vr(s, "n")]) == [7]
    assert s.get_boolean([_vr(s, "f")]) == [True]
    s.set_boolean([_vr(s, "f")], [False])
    assert s.f is False
    s.set_string([_vr(s, "s")], ["yz"])
    assert s.get_string([_vr(s, "s")]) == ["yz"]


def test_batched_access_keeps_type_checks_and_partial_effects():
    s, g = _Probe(instance_name="p"), _Probe(instance_name="g")
    mixed = [_vr(s, "a"), _vr(s, "n")]
    for obj, fn in ((s, s.get_real), (g, lambda v: Fmi2Slave.get_real(g, v))):
        with pytest.raises(TypeError, match="not of type Real"):
            fn(list(mixed))
    # pythonfmu sets the variables before the bad one, then raises: same here
    for obj, fn in ((s, s.set_real), (g, lambda v, x: Fmi2Slave.set_real(g, v, x))):
        with pytest.raises(TypeError, match="not of type Real"):
            fn(list(mixed), [9.0, 9.0])
        assert obj.a == 9.0 and obj.n == 3
    with pytest.raises(KeyError):
        s.get_real([999])


def test_property_and_custom_getter_keep_the_generic_path():
    class WithProperty(_Probe):
        @property
        def c(self):
            return self._c_store * 2.0

        @c.setter
        def c(self, v):
            self._c_store = v

    p = WithProperty(instance_name="w")
    vr = _vr(p, "c")
    p.set_real([vr], [1.5])
    assert p._c_store == 1.5 and p.get_real([vr]) == [3.0]
    q = _Probe(instance_name="q")
    q.vars[_vr(q, "b")].getter = lambda: 42.0
    assert q.get_real([_vr(q, "b")]) == [42.0]
    assert isinstance(q.vars[_vr(q, "b")], Real) and Integer and Boolean and String


def test_cached_getter_of_a_variable_not_in_the_instance_dict_uses_attribute_access():
    class ClassDefault(_Probe):
        c = 5.0                                    # a plain class attribute, not a descriptor

    s, g = ClassDefault(instance_name="k"), ClassDefault(instance_name="k2")
    for o in (s, g):
        del o.__dict__["c"]                        # c now resolves to the class attribute
    vrs = [_vr(s, "a"), _vr(s, "c")]
    assert s.get_real(list(vrs)) == Fmi2Slave.get_real(g, list(vrs)) == [1.5, 5.0]
    assert s.get_real([_vr(s, "c")]) == [5.0]
    s.set_real([_vr(s, "c")], [6.0])               # an instance attribute again
    assert s.get_real([_vr(s, "c")]) == [6.0] and s.get_real(list(vrs)) == [1.5, 6.0]
