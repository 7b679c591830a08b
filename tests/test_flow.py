"""Compiled integration: phase flows (DOP853 with error estimate, event location) and the RK
steps of the shooting formulation with their variational Jacobians."""
import casadi as ca
import numpy as np
import pytest
from scipy.integrate import DOP853
from scipy.integrate._ivp.rk import rk_step

from slipgen import rk
from slipgen.flow import build_flows
from slipgen.orbit import apex_state, gait_pattern
from slipgen.reference import ReferenceModel
from slipgen.simulate import Simulator
from slipgen.steps import compiled_steps, split_params, step_functions


@pytest.fixture(scope="module")
def hopper(compiled):
    cm = compiled("nc_hopper")
    pat = gait_pattern(cm.model, "HP")
    p = cm.params({"l_thrust": 0.2})
    x0 = apex_state(cm.model, {"y": 1.4, "dx": 0.3}, p)
    return cm, pat, p, x0


def _stance_state(cm, pat, p, x0):
    """The state just after touchdown (start of the damped stance phase)."""
    return Simulator(cm, pat).stride(x0, p).events[0].state_after


def test_compiled_dop853_step_and_error_equal_scipy(hopper):
    """One compiled step of the augmented stance flow z = (x, E_d) against scipy's own DOP853
    step (rk_step) and error norm on the lambdified equations."""
    cm, pat, p, x0 = hopper
    x = _stance_state(cm, pat, p, x0)
    ref = ReferenceModel(cm.model)
    n = cm.model.nq
    c, s = pat.phases[1].flags(cm.model.leg_names)

    def fun(t, z):
        xd = ref.dynamics(z[:-1], p, c, s)[0]
        return np.r_[xd, float(np.ravel(ref.power(z[:n], z[n:-1], p, s))[0])]

    z = np.r_[x, 0.0]
    h, tol = 0.05, 1e-10
    fl = build_flows(cm, pat)[1]
    fl.ws.p[:] = p
    Z, G, Gd, (j, e, lmin, E0, e_all) = fl.chunk(1, z, h, tol)
    solver = DOP853(fun, 0.0, z, 1.0, rtol=tol, atol=tol)
    K = np.empty((solver.n_stages + 1, z.size))
    z_ref, _ = rk_step(fun, 0.0, z, fun(0.0, z), h, solver.A, solver.B, solver.C, K)
    scale = tol + np.maximum(np.abs(z), np.abs(z_ref)) * tol
    e_ref = solver._estimate_error_norm(K, h, scale)
    assert np.abs(Z[0] - z_ref).max() < 1e-13
    assert Z[0, -1] > 0                                  # the damper dissipates
    assert e_all == pytest.approx(e_ref, rel=1e-6)
    assert e_ref > 1e-3                                  # a step size where the norm matters


def test_event_location_lands_on_the_guard(hopper):
    """Compiled Newton on the step length: g(Phi_d(z)) = 0 inside the step, and the reported
    event state is the flow at that d."""
    cm, pat, p, x0 = hopper
    fl = build_flows(cm, pat)[0]                         # flight, ends at touchdown
    fl.ws.p[:] = p
    z = np.r_[x0, 0.0]
    h = 0.2
    for _ in range(20):
        Z, G, Gd, info = fl.chunk(16, z, h, 1e-10)
        if info[0] < 16:
            break
        z = Z[-1].copy()
    j = int(info[0])
    za = z if j == 0 else Z[j - 1]
    d0 = h * G[j] / (G[j] - G[j + 1])
    ze, zr, (d, g, gd, Eb, Ea) = fl.event(za, d0, h)
    assert 0 < d < h and abs(g) < 1e-13 and gd < 0
    ze2, _, (_, g2, _, _, _) = fl.event(za, d, h, newton=False)
    assert np.abs(ze2 - ze).max() < 1e-15 and g2 == g
    legs = cm.call("legs", ze[:-1], p)
    assert abs(legs[1]) < 1e-13                          # foot height at touchdown
    assert Eb > Ea                                       # the impact dissipates


def test_repeated_strides_reuse_the_step_grid(hopper):
    """After the first stride the phase steps are fixed: strides are deterministic and the
    stride map is smooth (central differences at two steps agree)."""
    cm, pat, p, x0 = hopper
    sim = Simulator(cm, pat, tol=1e-12)
    sim.stride(x0, p)                                    # calibrates the phase steps
    a = sim.stride(x0, p).end
    steps = dict(sim._h)
    assert np.array_equal(sim.stride(x0, p).end, a) and sim._h == steps
    iy = cm.model.state_names.index("y")
    e = np.zeros_like(x0)
    e[iy] = 1.0
    d = [(sim.stride(x0 + h * e, p).end - sim.stride(x0 - h * e, p).end) / (2 * h)
         for h in (1e-3, 1e-4)]
    assert np.abs(d[0] - d[1]).max() < 1e-5 * max(1.0, np.abs(d[1]).max())


@pytest.mark.parametrize("method", ["rk4", "dop853"])
def test_step_jacobian_is_exact(method, hopper):
    """jac_rkstep (variational recursion) equals CasADi's AD of the symbolic step, with the
    free parameters among the differentiated inputs and the fixed ones constant."""
    cm, pat, p, x0 = hopper
    x = _stance_state(cm, pat, p, x0)
    c, s = (tuple(v) for v in pat.phases[1].flags(cm.model.leg_names))
    free = (cm.model.param_names.index("l_thrust"), cm.model.param_names.index("k_l"))
    fixed = split_params(len(p), free)
    ext = compiled_steps(cm, [(c, s)], method, free)[(c, s)]
    step_sx, _ = step_functions(cm, list(c), list(s), method, free)
    u, r = np.r_[0.07, p[list(free)]], p[fixed]
    assert np.abs(np.array(ext(x, u, r)) - np.array(step_sx(x, u, r))).max() < 1e-14
    Jx, Ju, Jr = (np.array(a) for a in ext.jacobian()(x, u, r, []))
    Rx, Ru, _ = (np.array(a) for a in step_sx.jacobian()(x, u, r, []))
    assert np.abs(Jx - Rx).max() < 1e-12 and np.abs(Ju - Ru).max() < 1e-12
    assert np.abs(Jx - np.eye(x.size)).max() > 1e-2       # a real step, not the identity
    assert np.abs(Ju[:, 2]).max() > 1e-6                   # the stiffness moves the step
    # the step itself against the tableau on the compiled dynamics
    f = cm.mode("dynamics", list(c))
    X = ca.MX.sym("x", x.size)
    xn = rk.step(lambda xi: f(xi, p, list(s)), X, 0.07, method)
    ref = np.array(ca.Function("r", [X], [xn])(x)).ravel()
    assert np.abs(np.array(ext(x, u, r)).ravel() - ref).max() < 1e-14


def test_threads_sharing_a_simulator_get_their_own_buffers(hopper):
    """Concurrent strides on one Simulator (Dask worker threads) equal serial ones."""
    from concurrent.futures import ThreadPoolExecutor

    cm, pat, p, x0 = hopper
    sim = Simulator(cm, pat)
    sim.stride(x0, p)
    starts = [x0 + np.eye(x0.size)[1] * 0.01 * k for k in range(8)]
    serial = [sim.stride(x, p).end for x in starts]
    with ThreadPoolExecutor(4) as pool:
        for _ in range(3):
            par = list(pool.map(lambda x: sim.stride(x, p).end, starts))
            assert all(np.array_equal(a, b) for a, b in zip(serial, par))


def test_max_step_gives_dense_samples_of_the_same_stride(hopper):
    """Plots ask for steps <= max_step: samples that dense, and the same stride to tolerance."""
    cm, pat, p, x0 = hopper
    coarse = Simulator(cm, pat).stride(x0, p)
    h = coarse.period / 300
    dense = Simulator(cm, pat, max_step=h).stride(x0, p)
    assert np.diff(dense.times).max() <= h * (1 + 1e-12)
    assert len(dense.times) > 300 > len(coarse.times)
    assert np.abs(dense.end - coarse.end).max() < 1e-9
    assert [e.name for e in dense.events] == [e.name for e in coarse.events]
