"""Continuation: the nc_hopper HP branch, its bifurcation, branch switching, stops."""
import itertools

import numpy as np
import pytest

from slipgen.continuation import Continuation, continue_gait
from slipgen.floquet import floquet
from slipgen.orbit import orbit_solver, solve_gait


@pytest.fixture(scope="module")
def hp_branches(compiled):
    cm = compiled("nc_hopper")
    return cm, continue_gait(cm, "HP", "y", 1.1, 8.78, switch=True, max_points=60, ds=0.05)


def test_hp_branch_spans_thesis_range_and_stops_at_full_compression(hp_branches):
    cm, branches = hp_branches
    main = branches[0]
    y = main.values("y")
    assert y[0] == pytest.approx(1.1) and np.all(np.diff(y) > 0)
    assert 8.4 < y[-1] < 8.78                       # thesis: HP up to y = 8.78
    assert "physical limit: leg length" in main.stop_reason
    lt = main.values("l_thrust")
    assert np.all(np.diff(lt) > 0) and 0.68 < lt[-1] < 0.75   # thesis: up to 0.72
    for o in main.points[::8]:
        assert o.residual < 1e-9


def test_branch_point_located_and_confirmed_by_fd_multipliers(hp_branches, compiled):
    cm, branches = hp_branches
    # near full compression (y > 8.4) the monodromy grows without bound (polar coordinates at
    # l -> 0) and magnitude-labelled trivial multipliers can flip the test functions' signs
    # (issue 17, item 3): count the branch points before that end
    bps = [sp for sp in branches[0].special_points if sp["type"] == "branch_point"
           and sp["value"] < 8.4]
    assert len(bps) == 1
    y_bp = bps[0]["value"]
    assert 1.15 < y_bp < 1.3                         # thesis: G2 leaves HP at y = 1.21
    mu1 = [sp for sp in branches[0].special_points if sp["type"] == "mu=+1"]
    assert mu1 and abs(mu1[0]["value"] - y_bp) < 1e-5
    # independent check: FD multipliers of separately solved orbits bracket +1
    solver = orbit_solver(cm, "HP")
    below = solve_gait(cm, "HP", {"y": y_bp - 0.01})
    above = solve_gait(cm, "HP", {"y": y_bp + 0.01})

    def crossing(o):
        mu = floquet(solver, o, "fd").multipliers
        return np.real(mu[np.argmin(np.abs(mu - 1))]) - 1

    assert crossing(below) * crossing(above) < 0


def test_forward_hopping_found_from_branch_point_without_seed(hp_branches):
    cm, branches = hp_branches
    switched = [b for b in branches[1:] if "branch_point" in b.provenance["label"]]
    assert len(switched) == 2
    ends = sorted(br.values("dx")[-1] for br in switched)
    assert ends[0] < -0.5 and ends[1] > 0.5          # backward and forward hopping
    fwd = max(switched, key=lambda b: b.values("dx")[-1])
    o = fwd.points[-1]
    assert o.apex["alpha"] < 0 < o.apex["dalpha"]    # leg behind, swinging forward (G2)
    assert o.controls["l_thrust"] > 0.12
    # backward hopping mirrors forward hopping: the same positive cost of transport (work
    # over m g |distance|) at the same |dx|, as the event-based ledger gives it
    from slipgen.energetics import orbit_energetics

    bwd = min(switched, key=lambda b: b.values("dx")[-1])
    pattern = orbit_solver(cm, "HP").pattern
    for br in (fwd, bwd):
        pt = br.points[-1]
        e, ref = pt.energetics, orbit_energetics(cm, pattern, pt)
        assert np.sign(e["distance"]) == np.sign(pt.apex["dx"]) != 0
        assert e["cost_of_transport"] > 0
        assert abs(e["cost_of_transport"] - ref["cost_of_transport"]) < 1e-7


def test_special_point_fields_and_branch_file(hp_branches, tmp_path):
    from slipgen.io import read_json, write_json

    _, branches = hp_branches
    f = write_json(tmp_path / "b.json", branches[0].to_dict())
    d = read_json(f)
    assert d["schema"] == "slipgen.branch/1" and d["parameter"] == "y"
    for key in ("apex", "controls", "multipliers", "stable", "period", "events"):
        assert key in d["points"][0]
    sp = d["special_points"][0]
    for key in ("type", "apex", "controls", "multipliers", "value"):
        assert key in sp
    assert d["provenance"]["model_hash"]


def test_fold_is_passed_slip_saddle_node(compiled):
    """SLIP running at a fixed angle of attack: the stable fixed point meets an unstable one at
    a minimum energy (saddle-node). Continuation in energy passes the fold and returns on the
    unstable side; the fold is located with a multiplier at +1."""
    cm = compiled("slip")
    br = continue_gait(cm, "run", "energy", 1784.8, 1000.0, max_points=120, ds_max=0.2)[0]
    E = br.values("energy")
    y = br.values("y")
    folds = [sp for sp in br.special_points if sp["type"] == "fold"]
    assert len(folds) == 1
    Ef = folds[0]["value"]
    assert 1000 < Ef < 1784.8 and abs(E.min() - Ef) < 1.0
    assert "parameter bound energy = 1784.8" in br.stop_reason       # came back up
    assert np.all(np.diff(y) > 0)                                      # y grows through the fold
    assert br.points[0].stable and not br.points[-1].stable
    assert any(sp["type"] == "mu=+1" and abs(sp["value"] - Ef) < 1e-3
               for sp in br.special_points)


def test_continuation_in_a_model_parameter(compiled):
    """nc_hopper HP at fixed apex height, continued in the radial damping b_l: less damping
    needs less thrust."""
    cm = compiled("nc_hopper")
    br = continue_gait(cm, "HP", "b_l", 1.0, 0.5, fixes={"y": 1.5}, max_points=30,
                       ds_max=0.2)[0]
    b = br.values("b_l")
    lt = br.values("l_thrust")
    assert b[0] == pytest.approx(1.0) and b[-1] == pytest.approx(0.5)
    assert np.all(np.diff(b) < 0) and np.all(np.diff(lt) < 0)
    assert all(o.apex["y"] == pytest.approx(1.5, abs=1e-9) for o in br.points)
    assert "parameter bound b_l = 0.5" in br.stop_reason


def _walking_orbit(cm):
    from slipgen.orbit import apex_state

    sv = orbit_solver(cm, "events:TD_L LO_R Apex swap")
    p = np.array(cm.model.param_vector(), float)
    prob, w0 = sv.from_state(apex_state(cm.model, {"y": 0.97, "dx": 0.3, "dalpha_L": 1.1}, p),
                             p)
    return sv, sv.solve(w0, prob, p, {"dx": 0.3})


@pytest.mark.parametrize("case", ["nc_hopper HP", "extended_slip_biped walking"])
def test_monodromy_from_residual_jacobian_equals_stride_map(compiled, case):
    """The continuation's monodromy (from the point's one evaluation) equals the stride map's
    implicit one: every section row periodic (nc_hopper), and a conservative swap gait with a
    leg in stance at the section (rows implied by energy and by the foot, on the chart)."""
    from slipgen.floquet import monodromy_exact

    name = case.split()[0]
    cm = compiled(name)
    if name == "nc_hopper":
        solver = orbit_solver(cm, "HP")
        o = solve_gait(cm, "HP", {"y": 1.7})
    else:
        solver, o = _walking_orbit(cm)
    c = Continuation(solver, "y" if name == "nc_hopper" else "dx", {},
                     o.param_vector(cm.model))
    prob = solver.problem_of(o)
    if name != "nc_hopper":
        assert prob.stance0 and prob.section_rows and prob.model.conservative
    w = np.array(o.unknowns)
    _, J = c.residual(prob, w)
    M = c._monodromy(prob, w, J)
    assert M.shape == (len(prob.independent),) * 2
    assert np.allclose(M, monodromy_exact(solver, o), rtol=1e-10, atol=1e-12)
    if prob.model.conservative:        # the energy gradient on the chart, from the same call
        p = o.param_vector(cm.model)
        assert np.allclose(prob.energy_gradient(w, p, c._evaluate(prob, w)[3]),
                           prob.energy_gradient(w, p), rtol=1e-12, atol=1e-14)


def _at_orbit(cm, gait, fixes):
    """(solver, continuation in y, problem, unknowns) at the gait's orbit with `fixes`."""
    solver = orbit_solver(cm, gait)
    o = solve_gait(cm, gait, fixes)
    c = Continuation(solver, "y", {}, o.param_vector(cm.model))
    return solver, c, solver.problem_of(o), np.array(o.unknowns)


def test_tangent_from_one_lu_is_the_null_vector_of_the_jacobian(compiled):
    """The corrector's tangent, from [J; t_prev] t = e_n, is the SVD's null vector of J
    (oriented along t_prev), for a t_prev far from it too."""
    _, c, prob, w = _at_orbit(compiled("nc_hopper"), "HP", {"y": 1.7})
    _, J = c.residual(prob, w)
    null = np.linalg.svd(J)[2][-1]
    rng = np.random.default_rng(3)
    for t_prev in (null + 0.01 * rng.standard_normal(null.size),
                   -null + 0.5 * rng.standard_normal(null.size)):
        t_prev /= np.linalg.norm(t_prev)
        t = c.tangent(prob, w, t_prev)
        assert np.linalg.norm(t) == pytest.approx(1.0, abs=1e-14) and t @ t_prev > 0
        assert np.allclose(t, np.sign(null @ t_prev) * null, rtol=0, atol=1e-10)
        assert np.max(np.abs(J @ t)) < 1e-10 * np.max(np.abs(J))


# -- cost per point (issue 18): same results from fewer corrector solves ----------------------

RAFF_REMY = {"k": 40.0, "omega_sq": 5.0}     # Raff & Remy's SLIP: extended_slip_hopper


@pytest.fixture(scope="module")
def raff_remy(compiled):
    cm = compiled("extended_slip_hopper")
    return cm, continue_gait(cm, "HP", "y", 1.01, 2.0, params=RAFF_REMY)[0]


def test_raff_remy_special_points_are_located_and_no_converged_point_is_wasted(raff_remy):
    """HP of the k = 40 SLIP over y in [1.01, 2]: the branch point at the closed-form
    y = 1 + pi^2 / 40 (flight time half a swing period), the period doublings there and at
    y = 1.2828093 (HP stable above it) and the branch point at 1.6144333, each located to 1e-8
    (values as before the step-control changes, which found them with 73 and then 52-55
    points against 27: multipliers paired crosswise made spurious jumps that halved the step;
    30 since steps near +-1 are held to ds_near).
    A point a multiplier jump rejects is used once the points before it pass the same test:
    almost none of them is thrown away (about one in three was: 38 corrector solves for 73
    points), and every accepted step passes it."""
    from slipgen.continuation import multiplier_jump
    from slipgen.continuation.problem import Point

    cm, br = raff_remy
    sp = [(s["type"], s["value"]) for s in br.special_points]
    y_bp = 1 + np.pi ** 2 / 40
    assert [t for t, _ in sp] == ["branch_point", "mu=+1", "period_doubling",
                                  "period_doubling", "branch_point", "mu=+1"]
    for (_, v), ref in zip(sp, [y_bp, y_bp, y_bp, 1.2828093248, 1.6144332847, 1.6144332847]):
        assert v == pytest.approx(ref, abs=1e-8)
    # Brent's method to a bracket of 1e-8 (ContinuationOptions.locate_tol): the closed form
    # to that, not just the 1e-6 reported
    assert all(s["located_to"] < 1e-8 for s in br.special_points)
    assert br.stop_reason == "parameter bound y = 2"
    assert br.stats["discarded_points"] <= 3 and len(br.points) <= 32
    # 371 when rejected points were redone, 253 when the period doubling at the branch
    # point was located afresh (65 iterations; 6 from the branch point's bracket), 194 when
    # each location step's corrector started on the tangent line of the bracket's start
    # (about 100 of them; from the Hermite interpolant of the bracket's ends, 15)
    assert br.stats["newton_iterations"] < 130
    pt = [Point(None, None, 0.0, o, {}, None) for o in br.points]
    jumps = [multiplier_jump(a, b) for a, b in zip(pt, pt[1:])]
    steps = np.abs(np.diff(br.values("y")))
    assert all(j <= 0.3 or s < 1e-4 for j, s in zip(jumps, steps))


def test_steps_near_plus_or_minus_one_are_short_enough_to_see_a_crossing_and_its_return(
        compiled):
    """extended_slip_hopper HP from y = 1.01 at the default ds_max 0.5: a multiplier crosses
    -1 and returns within dy = 0.024 (period doublings at 1.12337 / 1.14733) and again within
    0.056 (4.08425 / 4.14026, inside a cluster with branch points at 4.08425 and 4.16904). Steps
    from a point with a multiplier within 0.1 of +-1 are held to ds_near = 0.05: all 18
    special points are found, where without the cap (ds_near None) steps of up to 0.5 leave
    both pairs' test signs unchanged (10 found), and a converged point a multiplier jump kept
    for later is not taken from farther than the cap (it had stepped over the pair at
    2.11033 / 2.15854)."""
    cm = compiled("extended_slip_hopper")
    br = continue_gait(cm, "HP", "y", 1.01, 5.56)[0]
    sp = [(s["type"], s["value"]) for s in br.special_points]
    pd = [v for t, v in sp if t == "period_doubling"]
    assert len(sp) == 18
    for ref in (1.12337, 1.14733, 2.11033, 2.15854, 4.08425, 4.14026):
        assert min(abs(v - ref) for v in pd) < 1e-5
    bp = [v for t, v in sp if t == "branch_point"]
    for ref in (1.12337, 1.19086, 2.11033, 2.23382, 4.08425, 4.16904):
        assert min(abs(v - ref) for v in bp) < 1e-5
    wide = continue_gait(cm, "HP", "y", 1.01, 5.56, ds_near=None)[0]
    pd_wide = [s["value"] for s in wide.special_points if s["type"] == "period_doubling"]
    assert not any(abs(v - 1.14733) < 1e-3 or abs(v - 4.14026) < 1e-3 for v in pd_wide)
    zero = continue_gait(cm, "HP", "y", 1.01, 5.56, ds_near=0.0)[0]     # 0: no cap either
    assert [o.unknowns for o in zero.points] == [o.unknowns for o in wide.points]


def test_a_multiplier_jump_pairs_each_multiplier_with_its_nearest_move():
    """The two members of a complex pair near +1 listed in the other order are no jump (by
    sorted modulus they were paired crosswise: 2 |Im mu| = 0.6); a real move near -1 is."""
    from slipgen.continuation import multiplier_jump
    from slipgen.continuation.problem import Point
    from slipgen.orbit import Orbit

    def pt(mu):
        o = Orbit.__new__(Orbit)
        o.multipliers = [[1.0, 0.0]] + [[m.real, m.imag] for m in mu]
        o.multiplier_labels = ["trivial"] + [None] * len(mu)
        return Point(None, None, 0.0, o, {}, None)

    a = pt([0.9 + 0.3j, 0.9 - 0.3j, -0.2])
    assert multiplier_jump(a, pt([0.9 - 0.3j, 0.9001 + 0.3j, -0.2])) == pytest.approx(1e-4)
    assert multiplier_jump(a, pt([0.9 + 0.3j, 0.9 - 0.3j, -0.9])) == pytest.approx(0.7)


def test_multipliers_are_paired_by_least_total_move():
    """paired_moves's pairing is an optimal assignment (scipy's linear_sum_assignment gives the
    same total move) on shuffled, perturbed sets with conjugate pairs, both where the mutual
    nearest neighbours pair them and where they do not (large moves: collisions)."""
    from scipy.optimize import linear_sum_assignment

    from slipgen.continuation.special_points import paired_moves

    rng = np.random.default_rng(7)
    mutual = 0
    for trial in range(300):
        n = rng.integers(1, 5)
        z = rng.normal(size=n) + 1j * rng.normal(size=n)
        x = np.r_[z, np.conj(z), rng.normal(size=2)]
        y = rng.permutation(x + (10 ** rng.uniform(-6, 0)) * (rng.normal(size=x.size)
                                                             + 1j * rng.normal(size=x.size)))
        _, d = paired_moves(x, y)
        D = np.abs(x[:, None] - y[None, :])
        r, c = linear_sum_assignment(D)
        assert d.sum() == pytest.approx(D[r, c].sum(), rel=1e-12, abs=1e-15)
        jx, jy = np.argmin(D, axis=1), np.argmin(D, axis=0)
        mutual += np.array_equal(jy[jx], np.arange(x.size))
    assert 50 < mutual < 290


def test_a_mesh_coarsened_where_its_error_allows_keeps_the_branchs_results(raff_remy):
    """Raff & Remy's SLIP sits at the event-based check's floor (mesh error ~5e-14) on the
    default mesh: continuation doubles the explicit steps (fewer RK steps, a cheaper exact
    Jacobian at every later point) once the point there moves its multipliers by < 1e-7, and
    the special points stay where the default mesh puts them (within their location
    tolerance, 1e-6) with every point still within 1e-11 of its event-based re-simulation."""
    cm, br = raff_remy
    ref = continue_gait(cm, "HP", "y", 1.01, 2.0, params=RAFF_REMY, coarsen=False)[0]
    steps = [sum(o.discretisation["steps"]) for o in br.points]
    steps_ref = [sum(o.discretisation["steps"]) for o in ref.points]
    assert np.median(steps) < 0.7 * np.median(steps_ref)
    assert [s["type"] for s in br.special_points] == [s["type"] for s in ref.special_points]
    for s, r in zip(br.special_points, ref.special_points):
        assert s["value"] == pytest.approx(r["value"], abs=1e-6)
    assert max(o.stats["mesh_error"] for o in br.points) < 1e-11


def test_a_coarse_mesh_is_left_where_its_error_grows(compiled, monkeypatch):
    """nc_hopper HP from y = 1.3, coarsened below 1e-3 of the accuracy (the error model does
    not predict that it pays: 2^8 times 6e-13 is above COARSEN_KEEP): at y = 1.37 the stance
    phases go from 11 to 6 steps; at the next point the coarse mesh's error has grown to
    1.3e-10, beyond COARSEN_KEEP of the accuracy, and that point is solved on the default
    mesh again. Every point on a coarse mesh is within COARSEN_KEEP of the accuracy. With the
    error model's threshold the branch is not coarsened at all."""
    from slipgen.continuation import predictor
    from slipgen.continuation.predictor import COARSEN_KEEP

    cm = compiled("nc_hopper")
    plain = [sum(o.discretisation["steps"]) for o in
             continue_gait(cm, "HP", "y", 1.3, 3.0)[0].points]
    assert all(s >= 0.75 * r for s, r in zip(plain[1:], plain))
    monkeypatch.setattr(predictor, "coarsen_below", lambda order: 1e-3)
    br = continue_gait(cm, "HP", "y", 1.3, 3.0)[0]
    err = [o.stats["mesh_error"] for o in br.points]
    steps = [sum(o.discretisation["steps"]) for o in br.points]
    coarse = [i for i in range(1, len(steps)) if steps[i] < 0.75 * steps[i - 1]]
    assert coarse and br.stop_reason == "parameter bound y = 3"
    for i in coarse:
        assert err[i] < COARSEN_KEEP * 1e-9
        assert i + 1 < len(steps) and steps[i + 1] > 1.25 * steps[i]      # left at once


def test_a_coarse_mesh_that_moves_the_multipliers_is_refused(compiled, monkeypatch):
    """The coarse mesh must leave the point's multipliers where they were (to COARSEN_MU,
    paired by least total move): with no move allowed, the branch of the test above keeps the
    default mesh throughout; the distance pairs multipliers however they are ordered."""
    from slipgen.continuation import predictor
    from slipgen.continuation.problem import Point
    from slipgen.orbit import Orbit

    def pt(mu):
        o = Orbit.__new__(Orbit)
        o.multipliers = [[m.real, m.imag] for m in mu]
        return Point(None, None, 0.0, o, {}, None)

    a, b = pt([0.5 + 0.5j, 0.5 - 0.5j, 3.0]), pt([3.0 + 3e-6, 0.5 - 0.5j, 0.5 + 0.5j])
    assert predictor._multiplier_distance(a, b) == pytest.approx(1e-6)
    monkeypatch.setattr(predictor, "COARSEN_MU", 0.0)
    monkeypatch.setattr(predictor, "coarsen_below", lambda order: 1e-3)
    br = continue_gait(compiled("nc_hopper"), "HP", "y", 1.3, 3.0)[0]
    steps = [sum(o.discretisation["steps"]) for o in br.points]
    assert all(s >= 0.75 * r for s, r in zip(steps[1:], steps))


def test_a_branch_does_not_depend_on_what_the_process_ran_before(compiled):
    """The same branch after an unrelated one in the same process is the same, orbit for
    orbit (meshes, apex states, mesh errors): each run starts as a new solver would
    (OrbitSolver.forget: the simulators' learned step sizes, the stiffness rates of the last
    stride and the last solve's Jacobian dropped). Before, the first orbit's mesh took 21 steps in its first phase
    instead of 20 after the other branch, and the atlas found a family more or less in one
    process than in another."""
    cm = compiled("nc_hopper")

    def run():
        br = continue_gait(cm, "HP", "y", 1.3, 3.0)[0]
        return [(o.discretisation, o.unknowns, o.stats["mesh_error"]) for o in br.points]

    solve_gait(cm, "HP", {"y": 1.3})             # leaves its Jacobian for a neighbour's solve
    first = run()
    continue_gait(cm, "HP", "y", 1.1, 8.78, max_points=60)
    assert run() == first


def test_a_root_near_one_end_of_a_wide_bracket_is_located(compiled):
    """RP's half-stride multiplier through -1 (y = 1.1059281) bracketed by y = 1.0967 and
    1.10638: the secant lands next to the near end every time, with test values falling fast.
    That is progress, not a stall: located to 1e-6 (the stall rule gave up at 4.6e-5)."""
    _, c, prob, wa = _at_orbit(compiled("extended_slip_biped"), "RP", {"y": 1.0967})
    a = c.make_point(prob, wa, c.tangent(prob, wa, None, 1.0))
    wb = c.solve_at(prob, wa, 1.10638, a.J).w
    b = c.make_point(prob, wb, c.tangent(prob, wb, a.t))
    assert a.tests["mu_minus_one"] > 0 > b.tests["mu_minus_one"]
    sp = c._locate(a, b, "mu_minus_one")
    assert c.located_to < 1e-6 and sp.lam == pytest.approx(1.1059280904, abs=1e-6)
    mu = [complex(*m) for m, l in zip(sp.orbit.multipliers, sp.orbit.multiplier_labels)
          if not l]
    assert min(abs(m + 1) for m in mu) < 1e-5


def test_the_correctors_start_changes_its_iterations_not_its_point(compiled):
    """The corrector started from the parabola through the last two points (in the step's
    arclength plane), and with their exact Jacobians extrapolated along the branch, converges
    to the point the predictor start and the last Jacobian give, in fewer iterations."""
    from slipgen.continuation.predictor import PredictorCorrector

    _, c, prob, w0 = _at_orbit(compiled("nc_hopper"), "HP", {"y": 1.5})
    p0 = c.make_point(prob, w0, c.tangent(prob, w0, None, 1.0))
    w1 = c.correct(prob, w0 + 0.2 * p0.t, p0.t, p0.J).w
    p1 = c.make_point(prob, w1, c.tangent(prob, w1, p0.t))
    ds = 0.3
    guess = PredictorCorrector._guess([p0, p1], ds)
    assert abs(p1.t @ (guess - (p1.w + ds * p1.t))) < 1e-12      # in the arclength plane
    plain = c.correct(prob, p1.w + ds * p1.t, p1.t, p1.J)
    started = c.correct(prob, p1.w + ds * p1.t, p1.t, p1.J, guess)
    both = c.correct(prob, p1.w + ds * p1.t, p1.t, PredictorCorrector._J_guess([p0, p1], ds),
                     guess)                   # and the two points' Jacobians extrapolated
    assert plain.converged and started.converged and both.converged
    assert np.max(np.abs(started.w - plain.w)) < 1e-9
    assert np.max(np.abs(both.w - plain.w)) < 1e-9
    assert both.iterations < started.iterations < plain.iterations


def test_a_branch_simulates_each_point_once(compiled, monkeypatch):
    """One event-based stride per point: the mesh check's stride (on the gait's schedule) also
    calibrates the stiffness rates at the run's start and serves re-meshing, instead of a
    stride of its own each (nc_hopper HP y 1.3 -> 3.0 took 6 strides more than points; now
    the start solve's two, its check and one re-mesh), with the same branch."""
    from slipgen import simulate

    cm = compiled("nc_hopper")
    ref = continue_gait(cm, "HP", "y", 1.3, 3.0)[0]
    n = []
    stride = simulate.Simulator.stride
    monkeypatch.setattr(simulate.Simulator, "stride",
                        lambda self, x0, p: n.append(1) or stride(self, x0, p))
    br = continue_gait(cm, "HP", "y", 1.3, 3.0)[0]
    assert [o.unknowns for o in br.points] == [o.unknowns for o in ref.points]
    assert len(n) <= len(br.points) + 4
    for o in br.points:
        assert o.stats["mesh_error"] < 1e-9


def test_a_special_points_location_builds_only_the_orbits_it_keeps(compiled, monkeypatch):
    """The points a location makes are compared by their test functions; their orbits (the
    summary, energetics and multipliers attached) are made on first use only: on Raff & Remy's
    branch about one orbit per branch point and special point instead of one per point made
    (20 more there), with the same special points and orbits."""
    from slipgen import orbit as orbit_module

    cm = compiled("extended_slip_hopper")
    made = []
    make = orbit_module.OrbitSolver.make_orbit
    monkeypatch.setattr(orbit_module.OrbitSolver, "make_orbit",
                        lambda self, *a, **k: made.append(1) or make(self, *a, **k))
    br = continue_gait(cm, "HP", "y", 1.01, 2.0, params=RAFF_REMY)[0]
    assert len(made) <= len(br.points) + len(br.special_points) + 4
    assert [s["type"] for s in br.special_points] == [
        "branch_point", "mu=+1", "period_doubling", "period_doubling", "branch_point", "mu=+1"]
    for s in br.special_points:          # each special point's orbit is complete
        assert s["multipliers"] and s["orbit"]["energetics"] is not None


def test_a_branch_stops_where_the_leg_is_fully_compressed_between_rk_states(compiled):
    """extended_slip_hopper HP near full compression: the stance is steep and short, and the
    shortest leg falls between RK states. The branch stops at the 1% limit where energy puts
    it (m g y = m g l + k (l_0 - l)^2 / 2 at l = 0.01, body at rest: y = 5.4551), not at the
    parameter bound 5.56 with the leg through zero (its states alone had stayed above 1%);
    its last orbit's event-based stride keeps the leg above 1% less a sliver."""
    from slipgen.modelinfo import leg_index
    from slipgen.simulate import Simulator

    cm = compiled("extended_slip_hopper")
    br = continue_gait(cm, "HP", "y", 5.2, 5.56)[0]
    p = br.points[0].param_vector(cm.model)
    k, m, g = (p[cm.model.param_names.index(n)] for n in ("k", "m", "g"))
    y_end = 0.01 + k * 0.99 ** 2 / (2 * m * g)
    assert br.stop_reason.startswith("physical limit: leg length")
    assert y_end - 5e-3 < br.values("y")[-1] <= y_end + 1e-6
    o = br.points[-1]
    st = Simulator(cm, orbit_solver(cm, "HP").pattern).stride(o.apex_vector(cm.model), p)
    lengths = [cm.call("legs", x, p)[leg_index(0, "length")] for x in st.states]
    assert min(lengths) > 0.01 - 2e-4


class _CurveLocation:
    """SpecialPoints._locate on a known branch w(q) = (q, lambda(q)) in R^2: the corrector
    solves the arclength plane exactly, test functions are functions of q."""

    def __init__(self, curve, tests):
        from slipgen.continuation.problem import ContinuationOptions
        from slipgen.continuation.special_points import SpecialPoints

        self.curve, self.tests, self.solves = curve, tests, 0
        self.sp = type("Located", (SpecialPoints,), {})()
        self.sp.opt = ContinuationOptions()
        self.sp.lam = lambda prob, w: (w[1], np.array([0.0, 1.0]))
        self.sp.correct = self._correct
        self.sp.make_point = lambda prob, w, t: self._point(self._q)
        self.sp.tangent = lambda prob, w, t: t

    def _point(self, q):
        from slipgen.continuation.problem import Point

        w = self.curve(q)
        d = self.curve(q + 1e-7) - self.curve(q - 1e-7)
        return Point(w, d / np.linalg.norm(d), float(w[1]),
                     None, {k: f(q) for k, f in self.tests.items()}, None, np.eye(1))

    def _correct(self, prob, w_pred, t, J, guess):
        from scipy.optimize import brentq

        self.solves += 1
        s = float(t @ (w_pred - self.a.w))
        self._q = brentq(lambda q: t @ (self.curve(q) - self.a.w) - s, self.qa - 0.5,
                         self.qb + 0.5, xtol=1e-15)
        return type("Res", (), {"converged": True, "w": self.curve(self._q)})()

    def locate(self, qa, qb, key):
        self.qa, self.qb = qa, qb
        self.a, self.b = self._point(qa), self._point(qb)
        pt = self.sp._locate(self.a, self.b, key)
        return pt, self.sp.located_to


def test_a_branch_point_past_a_fold_inside_its_step_is_located_to_its_bracket():
    """A branch point (its test through zero at q = r) in a step that also passes a fold
    (lambda = -(q - 0.4)^2 turns at q = 0.4): the iterates' lambda lies outside the ends'
    lambda interval without any stall, so the stall rule keeps out of it (it stopped there
    after 3 solves with an error of 1.5e-3 at r = 0.41, reporting 1e-4); a test undefined at an iterate
    (NaN) ends the location with its bracket, and a test exactly zero at an iterate is a
    bracket of width 0."""
    lam = lambda q: -(q - 0.4) ** 2                                   # noqa: E731
    curve = lambda q: np.array([q, lam(q)])                          # noqa: E731
    for r, sharp in itertools.product((0.3, 0.41, 0.45, 0.6), (1.0, 4.0, 30.0)):
        c = _CurveLocation(curve, {"fold": lambda q: -2 * (q - 0.4), "branch_point":
                                   lambda q, r=r, k=sharp: np.tanh(k * (q - r))})
        pt, located_to = c.locate(0.0, 0.7, "branch_point")
        assert abs(pt.lam - lam(r)) < 1e-8 and located_to < 1e-8 and c.solves < 20
    nan = _CurveLocation(curve, {"branch_point": lambda q: np.tanh(q - 0.3) if q in (0.0, 0.7)
                                 else np.nan})
    pt, located_to = nan.locate(0.0, 0.7, "branch_point")
    assert nan.solves == 1 and located_to == pytest.approx(abs(lam(0.7) - lam(0.0)))
    zero = _CurveLocation(curve, {"branch_point": lambda q: 0.0 if abs(q - 0.35) < 1e-12
                                  else q - 0.35})
    pt, located_to = zero.locate(0.0, 0.7, "branch_point")
    assert located_to == 0.0 and pt.tests["branch_point"] == 0.0
