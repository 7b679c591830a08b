"""Gait discovery (issue 14): special points of every kind typed along a branch, and the
families leaving them found by switching into the untied, half-stride and two-stride patterns.
Model: Gan et al.'s extended_slip_biped (k = 20, w^2 = 5), hopping in place (HP, legs tied).
"""
import math

import numpy as np
import pytest

from slipgen.continuation import continue_gait
from slipgen.floquet import floquet
from slipgen.orbit import OrbitSolver, orbit_solver, solve_gait
from slipgen.simulate import Simulator
from slipgen.symmetry import Embedding, UntiedStrideMap, section_swap, symmetry_bases
from slipgen.floquet import central_differences

Y_BRANCH = 1 + math.pi ** 2 / (8 * 5.0)   # flight time = half a swing period (w^2 = 5)


@pytest.fixture(scope="module")
def hp_branch(compiled):
    cm = compiled("extended_slip_biped")
    return cm, continue_gait(cm, "HP", "y", 1.05, 2.0, ds_max=0.05, max_points=300)[0]


def _specials(branch, kind, switch=None):
    return [sp for sp in branch.special_points
            if sp["type"] == kind and (switch is None or sp["switch"] == switch)]


def test_every_special_point_of_hp_below_y2_is_found_and_typed(hp_branch):
    cm, br = hp_branch
    bps = _specials(br, "branch_point")
    assert abs(bps[0]["value"] - Y_BRANCH) < 1e-6          # closed form 1.2467401
    kinds = {(sp["type"], sp["switch"]) for sp in br.special_points}
    assert ("symmetry_breaking", "untie_swap") in kinds    # antisymmetric -1: legs alternate
    assert ("symmetry_breaking", "untie") in kinds         # antisymmetric +1
    assert ("period_doubling", "repeat") in kinds          # symmetric -1
    assert len(bps) == 2 and all(sp["value"] < 2 for sp in br.special_points)


def _untied_fd_multipliers(cm, y):
    """Antisymmetric and symmetric multipliers of an untied orbit solved on its own (Newton on
    the untied shooting system, started from the tied orbit written in it), by central
    differences of the event-based untied stride map."""
    tied = solve_gait(cm, "HP", fixes={"y": y})
    prob = OrbitSolver(cm, "HP").problem_of(tied)
    p = tied.param_vector(cm.model)
    E = Embedding.untie(prob)
    solver = orbit_solver(cm, E.prob.pattern.spec)
    orbit = solver.solve(E.unknowns(tied.unknowns, p), solver.problem(E.prob.disc), p, {"y": y})
    up = solver.problem_of(orbit)
    P = UntiedStrideMap(cm, prob.pattern, up)
    M = central_differences(lambda z: P(z, p), np.array(orbit.unknowns)[up.i_z], 1e-5)
    Qs, Qa = symmetry_bases(section_swap(up))
    return np.linalg.eigvals(Qs.T @ M @ Qs), np.linalg.eigvals(Qa.T @ M @ Qa)


def _crosses(before, after, at):
    """A real multiplier passes `at` between the two sets (nearest to `at` on either side)."""
    def side(mu):
        real = [m.real for m in mu if abs(m.imag) < 1e-9]
        nearest = min(real, key=lambda m: abs(m - at))
        return np.sign(abs(nearest) - 1)
    return side(before) != side(after)


@pytest.mark.parametrize("kind,switch,block,at", [
    ("symmetry_breaking", "untie_swap", 1, -1.0),
    ("symmetry_breaking", "untie", 1, 1.0),
    ("period_doubling", "repeat", 0, -1.0)])
def test_each_symmetry_point_is_bracketed_by_independent_fd_multipliers(
        hp_branch, kind, switch, block, at):
    cm, br = hp_branch
    sp = [s for s in _specials(br, kind, switch) if abs(s["value"] - Y_BRANCH) > 1e-3][0]
    v = sp["value"]
    lo = _untied_fd_multipliers(cm, v - 5e-3)[block]
    hi = _untied_fd_multipliers(cm, v + 5e-3)[block]
    assert _crosses(lo, hi, at)


def _switched(hp_branch, kind, switch, points=25):
    from slipgen.continuation import Continuation, ContinuationOptions

    cm, br = hp_branch
    sp = [s for s in _specials(br, kind, switch) if abs(s["value"] - Y_BRANCH) > 1e-3][0]
    solver = orbit_solver(cm, "HP")
    p = br.points[0].param_vector(cm.model)
    cont = Continuation(solver, "y", {}, p, ContinuationOptions(max_points=points, ds_max=0.05))
    (new,) = cont.switch(sp, "dx", "test")
    return cm, sp, new


def test_period_doubled_family_repeats_after_two_strides_not_one(hp_branch):
    cm, sp, new = _switched(hp_branch, "period_doubling", "repeat")
    assert new.gait.startswith("events:") and new.gait.count("Apex") == 2
    o = new.points[-1]
    solver = orbit_solver(cm, new.gait)
    assert solver.resimulate(o, tol=1e-12) < 1e-8          # two strides: periodic
    m = cm.model
    one = Simulator(cm, OrbitSolver(cm, "HP").pattern).stride(o.apex_vector(m),
                                                               o.param_vector(m))
    prob = solver.problem_of(o)
    x0 = o.apex_vector(m)
    assert np.max(np.abs(one.end[prob.section] - x0[prob.section])) > 1e-3   # one: not
    assert abs(o.apex["y"] - sp["value"]) > 1e-3            # away from the doubling point


def test_symmetry_broken_families_are_not_symmetric_but_periodic(hp_branch):
    cm, sp, new = _switched(hp_branch, "symmetry_breaking", "untie")
    o = new.points[-1]
    assert abs(o.apex["alpha_R"] - o.apex["alpha_L"]) + abs(o.apex["dalpha_R"] -
                                                            o.apex["dalpha_L"]) > 1e-3
    assert orbit_solver(cm, new.gait).resimulate(o, tol=1e-12) < 1e-8
    cm, sp, new = _switched(hp_branch, "symmetry_breaking", "untie_swap")
    o = new.points[-1]
    assert new.gait.endswith("swap")
    m = cm.model
    x = o.apex_vector(m)
    S = m.leg_swap()
    sec = orbit_solver(cm, new.gait).problem_of(o).free_section
    assert np.max(np.abs(x[sec] - x[S][sec])) > 1e-3        # not tied ...
    assert orbit_solver(cm, new.gait).resimulate(o, tol=1e-12) < 1e-8   # ... a half stride


# -- accuracy by target (issue 14, item 4) ------------------------------------------------------

def test_a_coarse_mesh_is_refined_until_the_orbit_meets_its_tolerance(compiled):
    from slipgen.errors import SolveError

    cm = compiled("nc_hopper")
    loose = solve_gait(cm, "HP", {"y": 1.5}, step=0.5, accuracy=1.0)
    assert loose.stats["mesh_refinements"] == 0 and loose.stats["mesh_error"] > 5e-11
    orbit = solve_gait(cm, "HP", {"y": 1.5}, step=0.5, accuracy=5e-11)
    assert orbit.stats["mesh_refinements"] >= 1 and orbit.stats["mesh_error"] <= 5e-11
    solver = orbit_solver(cm, "HP", step=0.5, accuracy=5e-11)
    x = orbit.apex_vector(cm.model)
    assert solver.resimulate(orbit) <= 5e-11 * max(1.0, np.max(np.abs(x)))
    with pytest.raises(SolveError, match="no longer falls"):     # below what can be checked
        solve_gait(cm, "HP", {"y": 1.5}, accuracy=1e-13)


def test_every_continuation_point_meets_the_tolerance(compiled):
    cm = compiled("nc_hopper")
    br = continue_gait(cm, "HP", "y", 1.3, 2.0, max_points=25, step=0.5, accuracy=5e-11)[0]
    errs = [o.stats["mesh_error"] for o in br.points[1:]]
    assert len(errs) > 5 and max(errs) <= 5e-11


def test_a_corrector_residual_is_iterated_away_not_refined(compiled):
    """With the corrector's tolerance loosened to 1e-6 its residual, carried through the
    stride, is the points' whole difference from the event-based re-simulation: iterated on
    towards round-off on the same mesh, every point meets 1e-9 without a finer mesh (the
    'mesh error floor' of unstable families was this)."""
    cm = compiled("nc_hopper")
    ref = continue_gait(cm, "HP", "y", 1.3, 2.0, max_points=15, coarsen=False)[0]
    br = continue_gait(cm, "HP", "y", 1.3, 2.0, max_points=15, tol=1e-6, coarsen=False)[0]
    assert br.stop_reason.startswith("parameter bound") and len(br.points) == len(ref.points)
    assert max(o.stats["mesh_error"] for o in br.points) <= 1e-9
    assert {tuple(o.discretisation["steps"]) for o in br.points} == \
        {tuple(o.discretisation["steps"]) for o in ref.points}


def test_fast_forward_hopping_agrees_with_an_independent_integration(compiled):
    """Gan's biped hopping forward (from HP's branch point at y = 1.614) up to dx ~ 5: every
    point meets 1e-9 against the event-based stride, and sampled orbits agree with scipy's
    DOP853 on the lambdified equations (reference.py) to 1e-8."""
    from slipgen.model import load_model
    from slipgen.reference import ReferenceModel, ReferenceSimulator

    cm = compiled("extended_slip_biped")
    # without the step cap near +-1 (a multiplier of the forward family is within 0.1 of +1
    # over dx 1.1-1.9: at ds_near it reaches dx 2.7 in these 90 points)
    brs = continue_gait(cm, "HP", "y", 1.58, 1.65, ds_max=0.2, max_points=90, switch=True,
                        ds_near=None)
    fwd = next(b for b in brs[1:] if b.special_points is not None and
               max(b.values("dx")) > 4.0)
    checked = [o for o in fwd.points if o.stats.get("mesh_error") is not None]
    assert max(o.stats["mesh_error"] for o in checked) <= 1e-9
    ref = ReferenceSimulator(ReferenceModel(load_model("extended_slip_biped")),
                             orbit_solver(cm, fwd.gait).pattern)
    m = cm.model
    prob = orbit_solver(cm, fwd.gait).problem_of(fwd.points[-1])
    for o in sorted(checked, key=lambda o: -o.apex["dx"])[:2]:
        x0 = o.apex_vector(m)
        end = ref.stride(x0, o.param_vector(m))[0]
        assert np.max(np.abs(end[prob.section] - x0[prob.section])) < 1e-8


# -- degenerate points (several multipliers crossing at one point) ----------------------------

def test_new_direction_removes_the_old_branchs_share_of_a_larger_null_space():
    from slipgen.continuation.switching import new_direction, null_space
    from slipgen.errors import SolveError

    rng = np.random.default_rng(1)
    Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    J = np.diag([3.0, 2.0, 1.0, 0.0, 0.0]) @ np.eye(5, 6) @ Q.T     # null space: Q[:, 3:]
    N = null_space(J)
    assert len(N) == 3
    t = new_direction(N, [Q[:, 3], Q[:, 4] + 0.1 * Q[:, 3]], "test")
    assert abs(abs(t @ Q[:, 5]) - 1) < 1e-12                          # the one new direction
    with pytest.raises(SolveError, match="leaving 2 new"):            # two: not guessed
        new_direction(N, [Q[:, 3]], "test")


def test_at_the_triple_point_each_switch_follows_its_own_new_family(hp_branch):
    """HP at y = 1 + pi^2/(8 w^2): a branch point, a period doubling and an antisymmetric -1 at
    one orbit. In the two-stride pattern the null space is 3-D (the old tangent, the branch
    point's direction, the doubling's); the period-doubled family leaves along the third, so it
    is not the branch point's family written twice: one stride of its orbit is not periodic."""
    from slipgen.continuation import Continuation, ContinuationOptions

    cm, br = hp_branch
    at = [s for s in br.special_points if abs(s["value"] - Y_BRANCH) < 1e-6]
    assert {(s["type"], s["switch"]) for s in at} >= {
        ("branch_point", "same"), ("period_doubling", "repeat"),
        ("symmetry_breaking", "untie_swap")}
    sp = next(s for s in at if s["type"] == "period_doubling")
    solver = orbit_solver(cm, "HP")
    m = cm.model
    p = br.points[0].param_vector(m)
    cont = Continuation(solver, "y", {}, p, ContinuationOptions(max_points=12, ds_max=0.05))
    (new,) = cont.switch(sp, "dx", "test")
    o = new.points[-1]
    two = orbit_solver(cm, new.gait)
    assert two.resimulate(o, tol=1e-12) < 1e-8
    one = Simulator(cm, OrbitSolver(cm, "HP").pattern).stride(o.apex_vector(m),
                                                               o.param_vector(m))
    sec = two.problem_of(o).section
    assert np.max(np.abs(one.end[sec] - o.apex_vector(m)[sec])) > 1e-4


def test_forward_hopping_ends_where_its_touchdown_grazes(hp_branch):
    """Forward hopping from HP's closed-form branch point (H1): speeding up, the feet reach
    the ground ever more slowly at touchdown (their retraction nearly cancels the body's
    fall). The family ends at dx ~ 2.19 where the touchdown grazes (foot vertical velocity ->
    0): as a physical limit with the margin, or where the stride map turns ill-conditioned on
    the way (the touchdown time's sensitivity grows as 1 / dy_f: multipliers 1e3-1e4). Before,
    the branch stopped on a re-simulation that had passed over the grazing foot."""
    from slipgen.continuation import Continuation, ContinuationOptions
    from slipgen.shooting import Discretisation

    cm, br = hp_branch
    m = cm.model
    sp = next(s for s in br.special_points if s["type"] == "branch_point"
              and s["switch"] == "same" and abs(s["value"] - Y_BRANCH) < 1e-6)
    solver = orbit_solver(cm, "HP")
    p = br.points[0].param_vector(m)
    opt = ContinuationOptions(max_points=120, ds=0.02, ds_max=0.2)
    base = Continuation(solver, "y", {}, p, opt)
    prob = solver.problem(Discretisation(**sp["discretisation"]))
    ix = prob.i_z.start + prob.z_names.index("dx")
    w, t = max(base.switch_directions(sp), key=lambda wt: wt[1][ix])
    h1 = Continuation(solver, "dx", {}, p, opt).run_from(prob, w, t, (-1e3, 1e3))
    last = h1.points[-1]
    mu = max(abs(complex(*v)) for v in last.multipliers)
    assert (h1.stop_reason.startswith("physical limit: touchdown of R with the foot falling")
            or (h1.stop_reason.startswith("accuracy: ill-conditioned") and mu > 1e3))
    assert last.apex["dx"] == pytest.approx(2.185, abs=0.01)
    lp = solver.problem_of(last)
    names = lp.summary_function[0]
    vals = lp.summary(np.array(last.unknowns), p)[0]
    falling = [v for n, v in zip(names, vals) if "with the foot falling" in n]
    assert falling and 0 <= min(falling) < 2e-3
    assert solver.resimulate(last, tol=1e-12) < 1e-7


# -- a family leaving feet that land together with one foot first ------------------------------

def test_a_family_leaving_a_together_gait_with_one_foot_first_is_followed(hp_branch):
    """GP1 (both feet land together: 'TD_R =TD_L LO_R =LO_L Apex swap', from HP's
    symmetry breaking at y = 1.17262) has a symmetry breaking of its own at y = 1.15447; the
    family leaving it (two half strides as one) would run two zero phases backwards (L before
    R, in one half at touchdown and in the other at liftoff): its corrector failed there, and
    the atlas listed it as not followed. In the two-stride pattern with those phases' events
    swapped ('TD_L =TD_R ...') the same orbit is the start, those phases grow along the
    branch, and every point re-simulates."""
    from slipgen.continuation import Continuation, ContinuationOptions
    from slipgen.errors import SolveError

    cm, br = hp_branch
    sb = next(s for s in br.special_points if s["type"] == "symmetry_breaking"
              and abs(s["value"] - 1.17262) < 1e-4)
    p = br.points[0].param_vector(cm.model)
    opt = ContinuationOptions(max_points=12, ds=0.02, ds_max=0.2, ds_near=None)
    (gp1,) = Continuation(orbit_solver(cm, "HP"), "y", {}, p, opt).switch(sb, "y", "GP1")
    assert gp1.gait == "events:TD_R =TD_L LO_R =LO_L Apex swap"
    sp = next(s for s in gp1.special_points if s["type"] == "symmetry_breaking")
    assert sp["value"] == pytest.approx(1.15447, abs=1e-4) and sp["switch"] == "repeat"
    cont = Continuation(orbit_solver(cm, gp1.gait), "y", {}, p, opt)
    c0, prob0, w0, t0 = cont.embedded_start(sp)            # the pattern as before
    with pytest.raises(SolveError, match="positive phase durations"):
        c0.run_from(prob0, w0, t0, (-1e3, 1e3))
    (new,) = cont.switch(sp, "y", "test")
    assert new.gait == "events:TD_L =TD_R LO_R =LO_L Apex TD_L =TD_R LO_R =LO_L Apex"
    solver = orbit_solver(cm, new.gait)
    first = solver.problem_of(new.points[0])
    assert new.points[0].apex["y"] == pytest.approx(sp["value"], abs=1e-3)
    zero = sorted(first.pattern.may_vanish)
    assert zero == [1, 3, 6, 8]
    T0, T1 = (np.array(o.unknowns)[first.i_T] for o in (new.points[0], new.points[-1]))
    assert np.all(T1[zero] > 1e-3) and np.all(T1[zero] > T0[zero])
    for o in new.points:
        assert o.stats["mesh_error"] < 1e-9
    # only a zero phase's events are swapped: on an open one the start would not be an orbit
    last = solver.problem_of(new.points[-1])
    with pytest.raises(SolveError, match="cannot be swapped"):
        Embedding.reorder(last, frozenset([zero[0]])).unknowns(new.points[-1].unknowns, p)


def test_a_branch_point_of_a_together_gait_is_left_with_one_foot_first(hp_branch):
    """GP1.2 (from HP's symmetry breaking at y = 1.70419) has a branch point at y = 1.65493
    where the crossing family, followed either way in the forward speed, runs a zero phase
    backwards (one foot's liftoff before the other's): both directions failed at the
    corrector. From the pattern with that phase's events swapped (Embedding.reorder: the same
    orbit, its equations met to 1e-10) the new direction is orthogonal to GP1.2's own there,
    the phase grows and the points re-simulate."""
    from slipgen.continuation import Continuation, ContinuationOptions
    from slipgen.shooting import Discretisation
    from slipgen.symmetry import Embedding

    cm, br = hp_branch
    sb = next(s for s in br.special_points if s["type"] == "symmetry_breaking"
              and abs(s["value"] - 1.70419) < 1e-4)
    p = br.points[0].param_vector(cm.model)
    far = ContinuationOptions(max_points=30, ds=0.02, ds_max=0.2, ds_near=None)
    opt = ContinuationOptions(max_points=60, ds=0.02, ds_max=0.2, ds_near=None)
    (gp,) = Continuation(orbit_solver(cm, "HP"), "y", {}, p, far).switch(sb, "y", "GP1.2")
    sp = next(s for s in gp.special_points if s["type"] == "branch_point")
    assert sp["value"] == pytest.approx(1.65493, abs=1e-4)
    solver = orbit_solver(cm, gp.gait)
    base = Continuation(solver, "y", {}, p, opt)
    c2 = Continuation(solver, "dx", {}, p, opt)
    prob = solver.problem(Discretisation(**sp["discretisation"]))
    starts = base.switch_directions(sp)
    for w, t in starts:                      # the pattern itself, either way: no orbit
        with pytest.raises(Exception, match="positive phase durations"):
            c2.run_from(prob, w, t, (-1e3, 1e3))
    w, t = starts[0]
    cont, prob2, w2, t2 = base.reordered_start(sp, w, t, "dx")
    (k,) = [j for j in sorted(prob.pattern.may_vanish) if t[prob.i_T][j] < -1e-8]
    assert prob2.pattern.spec != prob.pattern.spec
    assert Embedding.reorder(prob, frozenset([k])).check(w2, p) < 1e-9
    new = cont.run_from(prob2, w2, t2, (-1e3, 1e3))
    T = [np.array(o.unknowns)[prob2.i_T][k] for o in new.points[:12]]
    assert T[-1] > 1e-3 and all(b >= a - 1e-12 for a, b in zip(T, T[1:]))
    assert all(o.stats["mesh_error"] < 1e-9 for o in new.points)
    # the family turns (dx 0.0024 -> 0.287 -> back) and goes on past the speed it left
    # from: a switched branch is bounded by its lam_bounds, not by its own start (it had
    # stopped there, 'parameter bound dx = 0.00242826', after 41 orbits)
    dx = new.values("dx")
    assert max(dx) > 0.2 and min(dx) < dx[0] - 0.01
    assert not new.stop_reason.startswith("parameter bound")
