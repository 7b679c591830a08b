"""NumericFunction (buffered CasADi calls) against plain CasADi calls."""
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np
import pytest

from slipgen.calls import NumericFunction


def _function():
    x = ca.SX.sym("x", 3)
    A = ca.SX.sym("A", 2, 3)
    a = ca.SX.sym("a")
    y = ca.vertcat(ca.sin(x[0]) * a, x[1] * x[2], 0)
    return ca.Function("f", [x, A, a], [y, ca.jacobian(y, x), ca.mtimes(A, x), ca.dot(x, x),
                                        A.T * a])


def test_outputs_equal_casadi_call():
    f = _function()
    nf = NumericFunction(f)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, A, a = rng.normal(size=3), rng.normal(size=(2, 3)), float(rng.normal())
        got = nf(x, A, a)
        ref = [np.array(r, float) for r in f(x, A, a)]
        assert got[0].shape == (3,) and np.array_equal(got[0], ref[0].ravel())
        assert got[1].shape == (3, 3) and np.array_equal(got[1], ref[1])   # sparse Jacobian
        assert got[2].shape == (2,) and np.array_equal(got[2], ref[2].ravel())
        assert np.isscalar(got[3]) and got[3] == ref[3].item()
        assert got[4].shape == (3, 2) and np.array_equal(got[4], ref[4])   # column-major
    # results are copies: a later call does not change an earlier result
    first = nf(np.ones(3), np.ones((2, 3)), 1.0)[0]
    nf(np.zeros(3), np.ones((2, 3)), 1.0)
    assert first[1] == 1.0


def test_bad_arguments_raise():
    nf = NumericFunction(_function())
    with pytest.raises(ValueError, match="argument 0 has 2 values, expected 3"):
        nf(np.ones(2), np.ones((2, 3)), 1.0)
    with pytest.raises(ValueError):
        nf(1.0, np.ones((2, 3)), 1.0)      # a scalar is not broadcast
    with pytest.raises(TypeError):
        nf(np.ones(3), np.ones((2, 3)))


def test_threads_share_an_instance():
    f = _function()
    nf = NumericFunction(f)
    rng = np.random.default_rng(1)
    inputs = [(rng.normal(size=3), rng.normal(size=(2, 3)), float(rng.normal()))
              for _ in range(200)]

    def run(args):
        return nf(*args)[2]

    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(run, inputs))
    for args, g in zip(inputs, got):
        assert np.array_equal(g, np.array(f(*args)[2], float).ravel())
