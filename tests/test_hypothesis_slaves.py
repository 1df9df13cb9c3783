"""Property-based robustness of the four slave classes (hypothesis).

Each slave is instantiated directly in "FMU mode" (``logger`` in the
constructor's kwargs, as pythonfmu's C layer does), where the base class
turns every error into an fmi2Error log line and a False return instead of an
exception.  The contract checked on random, huge and non-finite inputs and
parameters:

* no call raises;
* after a successful initialization or a ``do_step`` that returned True,
  every Real output is finite;
* a failed initialization or a ``do_step`` that returned False has logged its
  reason (fmi2Discard or fmi2Error), and a failed initialization names the
  offending parameter.
"""
from __future__ import annotations

import math
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pythonfmu.enums import Fmi2Causality, Fmi2Status
from pythonfmu.variables import Integer, Real

from controller_fmu.slave import SMC
from estimator_fmu.slave import FTCEKF
from plant_fmu.slave import Quadrotor
from sensors_fmu.slave import Sensors

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy overflow on huge inputs

SLAVES = (Quadrotor, Sensors, FTCEKF, SMC)
H = 0.01
N_STEPS = 6

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])

#: random, huge and non-finite reals
WILD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e154, -1e154, 1e12, -1e12,
                     5e-324, 0.0, -0.0]),
    st.floats(-10.0, 10.0),
)
#: plausible values, so the slave is also exercised away from the extremes
SANE = st.floats(-3.0, 3.0)


def make(cls):
    return cls(instance_name=cls.__name__, logger=0)


def names(slave, causality, kind=Real):
    return [v.name for v in slave.vars.values()
            if v.causality == causality and isinstance(v, kind)]


def real_outputs(slave) -> dict:
    return {n: getattr(slave, n) for n in names(slave, Fmi2Causality.output)}


def reasons(slave) -> list[str]:
    return [m.msg for m in slave.log_queue if m.status in (Fmi2Status.discard, Fmi2Status.error)]


def assert_finite_outputs(slave, when: str) -> None:
    bad = {n: v for n, v in real_outputs(slave).items() if not math.isfinite(v)}
    assert not bad, f"{type(slave).__name__} {when}: non-finite outputs {bad} without an error status"


def initialize(slave) -> bool:
    """Initialize; True when it succeeded (the contract is asserted either way)."""
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    slave.exit_initialization_mode()
    if slave._initialized:
        assert_finite_outputs(slave, "after initialization")
        return True
    assert reasons(slave), "failed initialization without a logged reason"
    return False


def step_contract(slave, k: int) -> bool:
    n_before = len(reasons(slave))
    ok = slave.do_step(k * H, H)
    assert ok in (True, False)
    if ok:
        assert_finite_outputs(slave, f"after do_step #{k} returned True")
    else:
        assert len(reasons(slave)) > n_before, f"do_step #{k} returned False without a logged reason"
    return ok


@st.composite
def input_sequences(draw, cls):
    slave = make(cls)
    inputs = names(slave, Fmi2Causality.input)
    seq = []
    for _ in range(N_STEPS):
        chosen = draw(st.lists(st.sampled_from(inputs), max_size=len(inputs), unique=True))
        values = {n: draw(st.one_of(WILD, SANE)) for n in chosen}
        seq.append(values)
    return seq


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_random_inputs_never_raise_nor_output_nan_silently(cls):
    @SETTINGS
    @given(init_inputs=st.dictionaries(st.sampled_from(names(make(cls), Fmi2Causality.input)),
                                       st.one_of(WILD, SANE), max_size=4),
           seq=input_sequences(cls))
    def run(init_inputs, seq):
        s = make(cls)
        for n, v in init_inputs.items():
            setattr(s, n, v)
        if not initialize(s):
            # a refused initialization: every later step is refused, with a reason
            assert step_contract(s, 0) is False
            return
        for k, values in enumerate(seq):
            for n, v in values.items():
                setattr(s, n, v)
            if not step_contract(s, k):
                break
    run()


INT32 = st.one_of(st.integers(-2**31, 2**31 - 1), st.integers(-3, 200))


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_random_parameter_is_accepted_or_refused_by_name(cls):
    reals = names(make(cls), Fmi2Causality.parameter)
    ints = names(make(cls), Fmi2Causality.parameter, Integer)
    choice = st.one_of(st.tuples(st.sampled_from(reals), st.one_of(WILD, SANE)),
                       *([st.tuples(st.sampled_from(ints), INT32)] if ints else []))

    @SETTINGS
    @given(name_value=choice)
    def run(name_value):
        name, value = name_value
        s = make(cls)
        setattr(s, name, value)
        if not initialize(s):
            msg = " | ".join(reasons(s))
            assert re.search(rf"\b{name}\b", msg), f"{name} = {value!r} refused, but the message does not name it: {msg}"
            assert s.do_step(0.0, H) is False
            return
        for k in range(N_STEPS):
            if not step_contract(s, k):
                break
    run()


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_call_sequence_errors_are_logged_not_raised(cls):
    @SETTINGS
    @given(t=WILD, h=WILD)
    def run(t, h):
        s = make(cls)
        assert s.do_step(0.0, H) is False                      # before initialization
        assert any("without a successful initialization" in m for m in reasons(s))
        s = make(cls)
        assert initialize(s)
        ok = s.do_step(t, h)
        if ok:
            assert abs(t) <= 1e-6 * h and h > 0
            assert_finite_outputs(s, f"after do_step({t!r}, {h!r})")
        else:
            assert reasons(s)
    run()
