"""Stiff phases: the implicit Radau IIA steps of the shooting graph (exact Jacobians, order 5),
the per-phase choice of scheme and the graded start of a stiff phase after a mode switch."""
import casadi as ca
import numpy as np
import pytest

from slipgen import orbit as orbit_module
from slipgen import rk
from slipgen.floquet import floquet
from slipgen.orbit import Orbit, OrbitSolver, apex_state, gait_pattern, orbit_solver, solve_gait
from slipgen.errors import ModelError
from slipgen.simulate import Simulator
from slipgen.steps import compiled_steps, split_params


@pytest.fixture(scope="module")
def panto(compiled):
    cm = compiled("pantograph")
    pat = gait_pattern(cm.model, "HP")
    p = cm.params({"l_thrust": 0.008})
    x0 = apex_state(cm.model, {"y": 0.25}, p)
    liftoff = Simulator(cm, pat).stride(x0, p).events[2].state_after
    return cm, pat, p, x0, liftoff


@pytest.fixture(scope="module")
def implicit_orbit(compiled):
    cm = compiled("pantograph")
    solver = orbit_solver(cm, "HP")
    return cm, solver, solve_gait(cm, "HP")


def _step(cm, pat, k, method, free_names=("l_thrust",)):
    c, s = (tuple(v) for v in pat.phases[k].flags(cm.model.leg_names))
    free = tuple(cm.model.param_names.index(n) for n in free_names)
    return compiled_steps(cm, [(c, s)], method, free)[(c, s)], free


def test_radau_tableau_has_order_5_and_stage_order_3():
    A, b = (np.array(a) for a in rk.tableau("radau5"))
    c = A.sum(axis=1)
    assert np.allclose(b, A[-1]) and c[-1] == pytest.approx(1.0)        # stiffly accurate
    for k in range(1, 6):                                                # B(5)
        assert b @ c ** (k - 1) == pytest.approx(1 / k, abs=1e-15)
    for k in range(1, 4):                                                # C(3)
        assert np.abs(A @ c ** (k - 1) - c ** k / k).max() < 1e-15
    assert rk.order("radau5") == 5 and rk.is_implicit("radau5") and not rk.is_implicit("dop853")


@pytest.mark.parametrize("where,h", [("liftoff", 0.005), ("liftoff", 0.02), ("apex", 0.04)])
def test_implicit_step_jacobian_equals_finite_differences(panto, where, h):
    """jac_rkstep (implicit function theorem on the stage equations) against central
    differences of the same compiled step, in the state, the step and a free parameter; at
    the stiff transient right after liftoff (Newton needs many iterations) and at the apex."""
    cm, pat, p, x0, liftoff = panto
    ext, free = _step(cm, pat, 3 if where == "liftoff" else 0, "radau5",
                      ("l_thrust", "k_lin"))
    x = liftoff if where == "liftoff" else x0
    r = p[split_params(len(p), free)]
    v = np.r_[x, h, p[list(free)]]
    nx = x.size

    def step(v):
        xn, K = ext(v[:nx], v[nx:], r)
        return np.array(xn).ravel()

    assert np.all(np.isfinite(step(v)))
    xn, K = ext(x, v[nx:], r)               # the Jacobian is taken at the returned stages
    Jx, Ju, _, JKx, JKu, _ = (np.array(a) for a in ext.jacobian()(x, v[nx:], r, xn, K))
    J = np.hstack([Jx, Ju])
    fd = np.empty_like(J)
    for i in range(v.size):
        d = 1e-6 * max(1.0, abs(v[i]))
        e = np.zeros(v.size)
        e[i] = d
        fd[:, i] = (step(v + e) - step(v - e)) / (2 * d)
    assert np.abs(J - fd).max() <= 1e-7 * np.abs(J).max()
    assert np.abs(Jx - np.eye(nx)).max() > 1e-2
    if where == "liftoff":                  # the springs deflected: the stiffness moves it
        assert np.abs(Ju[:, 2]).max() > 1e-6


def test_implicit_step_has_order_5_on_a_smooth_phase(compiled):
    """Halving h over a fixed time on nc_hopper's stance (smooth, not stiff) shrinks the error
    by 2^5: the global error of an order-5 scheme (reference: DOP853 at a tiny step)."""
    cm = compiled("nc_hopper")
    pat = gait_pattern(cm.model, "HP")
    p = cm.params({"l_thrust": 0.2})
    x = Simulator(cm, pat).stride(apex_state(cm.model, {"y": 1.4, "dx": 0.3}, p),
                                  p).events[0].state_after
    T = 0.4

    def run(method, N):
        ext, free = _step(cm, pat, 1, method)
        r = p[split_params(len(p), free)]
        xs = x
        for _ in range(N):
            out = ext(xs, np.r_[T / N, p[list(free)]], r)
            xs = np.array(out[0] if isinstance(out, (list, tuple)) else out).ravel()
        return xs

    ref = run("dop853", 400)
    err = [np.abs(run("radau5", N) - ref).max() for N in (4, 8, 16)]
    assert err[-1] > 1e-12                                      # above round-off
    for a, b in zip(err, err[1:]):
        assert 2 ** 4.5 < a / b < 2 ** 5.6


def test_unconverged_stage_solve_is_nan_not_a_state(panto):
    """A step far too long for Newton on the stage equations returns NaN: never a wrong state."""
    cm, pat, p, x0, liftoff = panto
    ext, free = _step(cm, pat, 3, "radau5")
    r = p[split_params(len(p), free)]
    xn, K = ext(liftoff, np.r_[2.0, p[list(free)]], r)
    assert np.all(np.isnan(np.array(xn))) and np.all(np.isnan(np.array(K)))


def test_stiff_phases_get_the_implicit_scheme_and_a_graded_start(implicit_orbit):
    """The pantograph's flight phases (foot mode rate ~1250 per unit time) are integrated by
    radau5; the one after liftoff (a mode switch: a fast transient) starts with steps growing
    from rho h = TRANSIENT_RATE; the stance phases stay explicit; far fewer steps than the
    stability-bound DOP853 mesh."""
    cm, solver, o = implicit_orbit
    d = o.discretisation
    assert d["methods"] == ["radau5", "dop853", "dop853", "radau5"]
    assert d["first"][:3] == [1.0, 1.0, 1.0] and 0 < d["first"][3] < 0.01
    prob = solver.problem_of(o)
    T = np.asarray(o.unknowns)[prob.i_T]
    h = T[3] / prob.disc.segments[3] * prob.disc.step_fractions(3, 0)
    pv = o.param_vector(cm.model)
    x_lo = prob.reset(2, prob.phase_end_states(np.asarray(o.unknowns), pv)[2], pv)
    c, s = prob.pattern.phases[3].flags(cm.model.leg_names)
    rho = np.abs(np.linalg.eigvals(np.asarray(cm.mode("dfdx", c)(x_lo, pv, s), float))).max()
    assert rho > 1000                                   # the damped foot mode
    # TRANSIENT_RATE / rho on the seed stride, whose durations and rates differ a little
    assert 0.5 * rk.TRANSIENT_RATE < h[0] * rho < 2 * rk.TRANSIENT_RATE
    assert np.allclose(h[1:][h[1:] < h.max()] / h[:-1][h[1:] < h.max()], rk.GROWTH)
    assert h.sum() == pytest.approx(T[3] / prob.disc.segments[3], rel=1e-14)
    assert sum(a * b for a, b in zip(d["segments"], d["steps"])) < 100


def test_implicit_orbit_equals_the_explicit_one(compiled, implicit_orbit, monkeypatch):
    """The pantograph HP orbit on the implicit mesh equals the one on the explicit
    (stability-bound DOP853) mesh in apex state and period to 1e-8, re-simulates periodic to
    1e-9, and its exact multipliers (from the implicit steps' Jacobians) equal FD ones."""
    cm, solver, o = implicit_orbit
    monkeypatch.setattr(orbit_module, "STIFF_FACTOR", np.inf)
    ex = solve_gait(cm, "HP", step=0.0501)          # another solver: its own (explicit) mesh
    assert "methods" not in ex.discretisation
    assert sum(a * b for a, b in zip(ex.discretisation["segments"],
                                     ex.discretisation["steps"])) > 1000
    assert abs(o.period - ex.period) < 1e-8
    assert max(abs(o.apex[n] - ex.apex[n]) for n in o.apex) < 1e-8
    assert solver.resimulate(o) < 1e-9
    assert o.stats["mesh_error"] < 1e-9
    f_ex = floquet(solver, o, "exact")
    f_fd = floquet(solver, o, "fd", step=1e-6)
    M = np.abs(f_ex.monodromy).max()
    assert np.abs(f_ex.monodromy - f_fd.monodromy).max() < 1e-5 * (1 + M)
    for mu in f_ex.multipliers:
        assert np.min(np.abs(f_fd.multipliers - mu)) < 1e-5 * (1 + M)
    assert f_ex.stable == f_fd.stable


def test_graded_explicit_simulator_equals_the_equal_step_one(panto):
    """A graded start on the stiff phase after liftoff (DOP853 inside its stability region over
    the transient) gives the stride of the equal-step simulator at 1e-12 in a tenth of the
    steps; the implicit Radau flows (step-doubling error estimate) agree as well."""
    cm, pat, p, x0, _ = panto
    plain = Simulator(cm, pat, tol=1e-12)
    graded = Simulator(cm, pat, tol=1e-12, graded=[False, False, False, True])
    implicit = Simulator(cm, pat, tol=1e-12, methods=["radau5", "dop853", "dop853", "radau5"],
                         graded=[False, False, False, True])
    a, b, c = (s.stride(x0, p) for s in (plain, graded, implicit))
    a, b, c = (s.stride(x0, p) for s in (plain, graded, implicit))      # calibrated grids
    assert np.abs(b.end - a.end).max() < 1e-11 and abs(b.period - a.period) < 1e-12
    assert np.abs(c.end - a.end).max() < 1e-10 and abs(c.period - a.period) < 1e-10
    assert graded._steps[3] * 5 < plain._steps[3]
    assert implicit._steps[3] * 5 < plain._steps[3]
    assert abs(b.energy["balance_residual"]) < 1e-10
    # the grid stays fixed: a repeated stride is bit-identical
    assert np.array_equal(graded.stride(x0, p).end, b.end)


def test_non_stiff_models_keep_the_explicit_scheme(compiled):
    cm = compiled("nc_hopper")
    o = solve_gait(cm, "HP", {"y": 1.5})
    assert set(o.discretisation) == {"segments", "steps", "method"}
    assert o.discretisation["method"] == "dop853"


def test_orbit_file_discretisation_fields_are_checked(implicit_orbit):
    cm, solver, o = implicit_orbit
    d = o.to_dict()
    back = Orbit.from_dict(d, "orbit")
    assert solver.problem_of(back).disc.key() == solver.problem_of(o).disc.key()
    for bad in ({"first": [2.0, 1.0, 1.0, 1.0]}, {"methods": ["radau5"]},
                {"first": [0.5, 1.0]}, {"methods": [1, 2, 3, 4]}):
        dd = dict(d, discretisation={**d["discretisation"], **bad})
        with pytest.raises(ModelError, match="discretisation"):
            Orbit.from_dict(dd, "orbit")
    dd = dict(d, discretisation={**d["discretisation"], "methods": ["x"] * 4})
    with pytest.raises(ModelError, match="unusable discretisation"):
        solver.problem_of(Orbit.from_dict(dd, "orbit"))


def test_ipopt_runs_through_the_implicit_steps(compiled):
    """slipgen optimize on the pantograph: its program holds the symbolic Radau steps (CasADi
    differentiates through the stage Newton); the least thrust holding y = 0.26 over the rest
    angle alpha_0 is found, is stationary, and is a minimum among the orbits solved on either
    side."""
    from slipgen.optimize import optimize_gait

    cm = compiled("pantograph")
    res = optimize_gait(cm, "HP", "l_thrust", "minimize", ["alpha_0"], {"y": 0.26},
                        floquet=False)[0]
    opt = res["optimization"]
    assert opt["status"] == "Solve_Succeeded" and opt["kkt_residual"] < 1e-8
    assert res["discretisation"]["methods"][0] == "radau5"
    o = solve_gait(cm, "HP", {"y": 0.26}, params={"alpha_0": opt["free"]["alpha_0"]})
    assert abs(o.controls["l_thrust"] - res["controls"]["l_thrust"]) < 1e-9
    assert abs(o.apex["q1"] - res["apex"]["q1"]) < 1e-7
    for da in (-1e-3, 1e-3):                            # a minimum over alpha_0
        o2 = solve_gait(cm, "HP", {"y": 0.26}, params={"alpha_0": opt["free"]["alpha_0"] + da})
        assert o2.controls["l_thrust"] > o.controls["l_thrust"]


def test_second_order_stage_newton_equals_the_full_one(panto):
    """A Radau IIA step of a system in second-order form solves each Newton correction for the
    velocity stages alone (the position stages are linear in them and follow): the same step
    and stages as Newton on the full stage system, right after liftoff (the stiff transient,
    up to steps where Newton on the velocity stages alone, positions eliminated, was seen to
    find another root) and at the apex. The flow's augmented state (x, E_d) is not in that
    form."""

    from slipgen import steps

    cm, pat, p, x0, liftoff = panto
    n = cm.model.nq
    c, s = pat.phases[3].flags(cm.model.leg_names)
    x, pF, r, f = steps._mode_rhs(cm, c, s, ())
    assert steps.second_order(x, f, n)
    e = ca.SX.sym("e")
    assert not steps.second_order(ca.vertcat(x, e), ca.vertcat(f, x[n] ** 2), n)
    assert not steps.second_order(x, ca.vertcat(f[n:], f[:n]), n)
    FJ = ca.Function("fj", [x, pF, r], [f, ca.jacobian(f, x), ca.jacobian(f, pF)])
    xm, hm, rm = ca.MX.sym("x", x.shape[0]), ca.MX.sym("h"), ca.MX.sym("r", r.shape[0])
    pm = ca.MX(0, 1)
    out = [ca.Function(f"step{k}", [xm, hm, rm], list(steps.implicit_step(
        FJ, xm, hm, [pm, rm], "radau5", k))) for k in (None, n)]
    for xs, h in ((liftoff, 0.005), (liftoff, 0.03), (liftoff, 0.05), (x0, 0.04)):
        (xa, Ka), (xb, Kb) = ([np.array(v).ravel() for v in F(xs, h, p)] for F in out)
        assert np.all(np.isfinite(xb)) and np.abs(xb - xs).max() > 1e-6
        assert np.abs(xa - xb).max() < 1e-13 * (1 + np.abs(xa).max())
        assert np.abs(Ka - Kb).max() < 1e-12 * (1 + np.abs(Ka).max())


def test_steps_are_called_in_sequence_in_the_shooting_graph(implicit_orbit):
    """The shooting residual calls each RK step itself, Radau steps of a stiff phase and
    DOP853 steps alike (a map's derivative cost twice the implicit steps' Jacobians and
    10-25% more for the explicit ones): one call per step, no map."""
    import collections

    cm, solver, o = implicit_orbit
    prob = solver.problem_of(o)
    f = solver.residual_only(prob, list(o.fixes)).function
    calls = collections.Counter(f.instruction_MX(k).which_function().name()
                                for k in range(f.n_instructions())
                                if f.instruction_id(k) == ca.OP_CALL)
    d = prob.disc
    implicit = [k for k in range(len(d.segments)) if rk.is_implicit(d.phase_method(k))]
    assert implicit == [0, 3]
    assert calls["rkstep"] == sum(d.segments[k] * d.steps[k] for k in range(len(d.segments)))
    assert not [name for name in calls if name.startswith("mapaccum")]


@pytest.mark.parametrize("T", [0.05, 0.317, 1.3])
@pytest.mark.parametrize("rho", [300.0, 1255.0, 5e4])
def test_graded_steps_reach_the_equal_step(T, rho):
    """The graded start of a segment: steps from h0 = TRANSIENT_RATE / rho growing by GROWTH
    up to the equal steps (at least 4, none above h) that fill the segment."""
    from slipgen.shooting import Discretisation

    h, h0 = 0.0445, rk.TRANSIENT_RATE / rho
    n, first = OrbitSolver._graded_steps(T, h, h0, 8)
    d = Discretisation([1], [n], "radau5", None, [first])
    steps = T * d.step_fractions(0, 0)
    assert steps.sum() == pytest.approx(T, rel=1e-14)
    ramp = Discretisation.ramp_steps(first)
    eq = steps[ramp:]
    assert len(eq) >= 4 and np.ptp(eq) < 1e-14 * T and eq[0] <= h * (1 + 1e-12)
    assert np.allclose(steps[1:ramp] / steps[:ramp - 1], rk.GROWTH, rtol=1e-12)
    assert h0 / rk.GROWTH < steps[0] < h0 * rk.GROWTH
    assert steps[ramp - 1] < eq[0] <= steps[ramp - 1] * rk.GROWTH ** 2


def test_the_pantograph_ledger_resolves_the_damped_foot_mode(implicit_orbit, monkeypatch):
    """The ledger's damper work (Gauss panels graded from each phase's start, where the foot
    mode decays at rho ~ 1250) sums with the switch work and touchdown loss to the energy
    change (residual < 1e-9) and equals the simulator's own dissipation integral E_d and the
    shooting graph's balance; on equal panels (the earlier quadrature) it missed 0.0022 of
    0.066, and a solve whose ledger does not close that way is refused."""
    from slipgen import energetics, jobs
    from slipgen.energetics import orbit_energetics, shooting_energetics
    from slipgen.errors import SolveError

    cm, solver, o = implicit_orbit
    e = orbit_energetics(cm, solver.pattern, o)
    assert abs(e["balance_residual"]) < 1e-9
    st = Simulator(cm, solver.pattern).stride(o.apex_vector(cm.model), o.param_vector(cm.model))
    assert abs(e["dissipated"] - st.energy["dissipated"]) < 1e-9
    prob = solver.problem_of(o)
    sh = shooting_energetics(prob, np.array(o.unknowns), o.param_vector(cm.model))
    assert abs(e["dissipated"] - sh["dissipated"]) < 1e-7
    edges = energetics.panel_edges(0.5, 0.045, 1250.0)
    assert edges[1] == pytest.approx(1 / 1250) and edges[-1] == 0.5
    assert np.all(np.diff(edges) <= 0.045 + 1e-15) and np.all(np.diff(edges) > 0)
    monkeypatch.setattr(energetics, "panel_edges",
                        lambda T, h, rho: np.linspace(0.0, T, max(2, int(np.ceil(T / h)) + 1)))
    coarse = orbit_energetics(cm, solver.pattern, o)
    assert abs(coarse["balance_residual"]) > 1e-3
    with pytest.raises(SolveError, match="energy ledger does not close"):
        jobs.solve(cm, "HP", seed=o)
