"""The derived equations of motion against the thesis and against physics."""
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from slipgen.mechanics import Mechanics
from slipgen.model import load_model

from conftest import MODEL_NAMES


@pytest.fixture(scope="module")
def nc():
    return Mechanics(load_model("nc_hopper"))


def _sym(*names):
    return [sp.Symbol(n, real=True) for n in names]


def test_nc_hopper_mass_matrix_is_thesis_3_4(nc):
    x, y, a, l = _sym("x", "y", "alpha", "l")
    m_b, m_f = _sym("m_b", "m_f")
    M34 = sp.Matrix([[m_b + m_f, 0, sp.cos(a) * l * m_f, sp.sin(a) * m_f],
                     [0, m_b + m_f, sp.sin(a) * l * m_f, -sp.cos(a) * m_f],
                     [sp.cos(a) * l * m_f, sp.sin(a) * l * m_f, l ** 2 * m_f, 0],
                     [sp.sin(a) * m_f, -sp.cos(a) * m_f, 0, m_f]])
    assert sp.simplify(nc.M - M34) == sp.zeros(4, 4)


def test_nc_hopper_contact_jacobian_is_thesis_3_9(nc):
    a, l = _sym("alpha", "l")
    J39 = sp.Matrix([[1, 0, sp.cos(a) * l, sp.sin(a)], [0, 1, sp.sin(a) * l, -sp.cos(a)]])
    assert sp.simplify(nc.legs[0].J - J39) == sp.zeros(2, 4)


def test_nc_hopper_bias_is_corrected_3_5(nc):
    """MODELS.md: every printed entry of (3.5) has the wrong sign; this is the corrected b."""
    a, l, da, dl, m_b, m_f, g = _sym("alpha", "l", "dalpha", "dl", "m_b", "m_f", "g")
    b = sp.Matrix([m_f * da * (2 * sp.cos(a) * dl - l * sp.sin(a) * da),
                   (m_b + m_f) * g + m_f * (l * sp.cos(a) * da ** 2 + 2 * sp.sin(a) * da * dl),
                   m_f * l * (g * sp.sin(a) + 2 * da * dl),
                   -m_f * (l * da ** 2 + g * sp.cos(a))])
    assert sp.simplify(nc.b - b) == sp.zeros(4, 1)
    printed = -b  # the thesis's printed signs
    assert sp.simplify(nc.b - printed) != sp.zeros(4, 1)


def test_nc_hopper_contact_force_formula_3_10_matches_kkt(compiled):
    """lambda from the thesis's closed form (3.10) equals the compiled KKT solve."""
    cm = compiled("nc_hopper")
    me = Mechanics(cm.model)
    lam = me.contact_forces_expr([0])
    f = sp.lambdify([list(me.q), list(me.qd), me.p, me.thrust], lam, "numpy")
    rng = np.random.default_rng(1)
    p = cm.params()
    for _ in range(5):
        x = np.array([0, 1.0, *rng.uniform(-0.4, 0.4, 1), rng.uniform(0.8, 1.0),
                      *rng.uniform(-1, 1, 4)])
        ref = np.ravel(f(x[:4], x[4:], p, [1.0]))
        got = np.array(cm.mode("contact_force", [1.0])(x, p, [1.0]), float).ravel()
        assert np.allclose(got, ref, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_mass_matrix_symmetric_positive_definite(name, compiled):
    """M is SPD on the massive coordinates; massless legs' coordinates carry no inertia."""
    cm = compiled(name)
    model = cm.model
    me = Mechanics(model)
    f = sp.lambdify([list(me.q), list(me.qd), me.p, me.thrust], me.M, "numpy")
    massless = {model.q.index(c) for leg in model.legs if leg.massless
                for c in (leg.angle, leg.length)}
    keep = [i for i in range(model.nq) if i not in massless]
    p = cm.params()

    @settings(max_examples=40, deadline=None)
    @given(st.lists(st.floats(-3, 3), min_size=model.nq, max_size=model.nq))
    def check(qv):
        q = np.array(qv)
        for leg in model.legs:  # keep lengths positive where they are coordinates
            if leg.length in model.q:
                i = model.q.index(leg.length)
                q[i] = 0.3 + abs(q[i])
        M = np.asarray(f(q, np.zeros(model.nq), p, [0.0] * len(model.legs)), float)
        assert np.allclose(M, M.T, atol=1e-14)
        Mk = M[np.ix_(keep, keep)]
        assert np.linalg.eigvalsh(Mk).min() > 1e-9 * np.abs(Mk).max()
        if massless:
            assert np.all(M[sorted(massless)] == 0)

    check()


def test_pantograph_kinematics_with_modal_lengths():
    """With l2 = l1 + l3 the toe is at hip + 2L cos(q3/2) e(q1 + q3/2) (MODELS.md)."""
    model = load_model("pantograph")
    me = Mechanics(model)
    foot = me.legs[0].foot
    l1, l3, beta = 0.05, 0.065, 0.426
    vals = {sp.Symbol("l_thigh", real=True): l1, sp.Symbol("l_foot", real=True): l3,
            sp.Symbol("l_shank", real=True): l1 + l3, sp.Symbol("beta", real=True): beta}
    q1, q2, x, y = _sym("q1", "q2", "x", "y")
    rng = np.random.default_rng(3)
    for _ in range(5):
        v = {**vals, q1: rng.uniform(-1, 1), q2: rng.uniform(-3, 3), x: 0.1, y: 0.3}
        q3 = beta * (v[q2] - v[q1])
        L = l1 + l3
        expect = (0.1 + 2 * L * np.cos(q3 / 2) * np.sin(v[q1] + q3 / 2),
                  0.3 - 2 * L * np.cos(q3 / 2) * np.cos(v[q1] + q3 / 2))
        got = [float(e.subs(v)) for e in foot]
        assert np.allclose(got, expect, atol=1e-12)
        assert np.isclose(float(me.legs[0].length.subs(v)), 2 * L * abs(np.cos(q3 / 2)))
