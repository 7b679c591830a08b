"""Full-state Floquet analysis of symmetric gaits (issue 14, item 1).

A tied gait's multipliers come from the untied system at the tied orbit, split by the leg swap;
a swap gait's half-stride multipliers come with their squares, the full-stride ones.
"""
import numpy as np
import pytest

from slipgen.floquet import central_differences, floquet, monodromy_exact
from slipgen.orbit import OrbitSolver, solve_gait
from slipgen.simulate import Simulator, mirrored
from slipgen.symmetry import Untied, UntiedStrideMap, section_swap, split_events


def _sorted(mu):
    return np.array(sorted(np.asarray(mu, complex), key=lambda m: (-abs(m), m.real, m.imag)))


@pytest.mark.parametrize("name,y", [("extended_slip_biped", 1.1), ("extended_slip_biped", 1.6),
                                    ("nc_biped", 1.3)])
def test_tied_full_state_monodromy_equals_central_differences_of_the_untied_map(
        compiled, name, y):
    cm = compiled(name)
    solver = OrbitSolver(cm, "HP")
    orbit = solve_gait(cm, "HP", fixes={"y": y})
    exact = floquet(solver, orbit, "exact")
    fd = floquet(solver, orbit, "fd", step=1e-5)
    assert exact.monodromy.shape == (len(exact.states),) * 2
    assert any(n.endswith("_L") for n in exact.states)          # the untied section
    assert np.max(np.abs(exact.monodromy - fd.monodromy)) < 1e-7
    assert np.max(np.abs(_sorted(exact.multipliers) - _sorted(fd.multipliers))) < 1e-7
    assert exact.symmetry == fd.symmetry or sorted(exact.symmetry) == sorted(fd.symmetry)
    # the symmetric block is the reduced (tied) analysis
    prob = solver.problem_of(orbit)
    M_red = monodromy_exact(solver, orbit)
    sym = [m for m, s in zip(exact.multipliers, exact.symmetry) if s == "symmetric"]
    assert np.max(np.abs(_sorted(sym) - _sorted(np.linalg.eigvals(M_red)))) < 1e-9
    anti = [m for m, s in zip(exact.multipliers, exact.symmetry) if s == "antisymmetric"]
    assert len(sym) == len(prob.z_names) and len(anti) == len(exact.states) - len(sym)
    # stability is decided by every non-trivial multiplier, antisymmetric ones included
    nontrivial = [abs(m) for m, l in zip(exact.multipliers, exact.labels) if not l]
    assert exact.stable == (max(nontrivial) < 1)


def test_untied_unknowns_solve_the_untied_shooting_system(compiled):
    cm = compiled("nc_biped")
    solver = OrbitSolver(cm, "HP")
    orbit = solve_gait(cm, "HP")
    prob = solver.problem_of(orbit)
    U = Untied(prob)
    assert U.prob.pattern.event_names == ["TD_R", "TD_L", "Thrust_R", "Thrust_L", "LO_R",
                                           "LO_L", "Apex"]
    p = orbit.param_vector(cm.model)
    w = U.unknowns(orbit.unknowns, p)
    assert U.check(w, p) < 1e-9
    T = w[U.prob.i_T]
    assert list(T[[1, 3, 5]]) == [0.0, 0.0, 0.0]
    # S commutes with the full monodromy at the symmetric orbit
    M = floquet(solver, orbit).monodromy
    S = section_swap(U.prob)
    assert np.max(np.abs(S @ M - M @ S)) < 1e-10


def _antisymmetric_direction(solver, orbit, scale):
    """(untied problem, section state z, p, S, a): a = scale (e_alpha_R - S e_alpha_R)."""
    prob = solver.problem_of(orbit)
    U = solver.untied(prob)
    p = orbit.param_vector(solver.model)
    z = U.unknowns(orbit.unknowns, p)[U.prob.i_z]
    S = section_swap(U.prob)
    a = np.zeros_like(z)
    a[U.prob.z_names.index("alpha_R")] = scale
    return prob, U, z, p, S, a - S @ a


def test_untied_stride_map_takes_the_events_in_the_order_the_motion_gives(compiled):
    """An antisymmetric perturbation makes one foot land first; either sign is handled, and the
    two results are mirror images (P(z - h a) = S P(z + h a) for S z = z, S a = -a)."""
    cm = compiled("extended_slip_biped")
    solver = OrbitSolver(cm, "HP")
    orbit = solve_gait(cm, "HP", fixes={"y": 1.3})
    prob, U, z, p, S, a = _antisymmetric_direction(solver, orbit, 1e-3)
    P = UntiedStrideMap(cm, prob.pattern, U.prob)
    assert np.max(np.abs(P(z - a, p) - S @ P(z + a, p))) < 1e-10
    assert np.max(np.abs(P(z + a, p) - P(z - a, p))) > 1e-5


def test_split_events_refuses_an_order_that_is_not_a_permutation(compiled):
    cm = compiled("extended_slip_biped")
    pattern = OrbitSolver(cm, "HP").pattern
    with pytest.raises(ValueError):
        split_events(pattern, {0: ("R", "R")})


def test_swap_gait_full_stride_multipliers_are_squares_and_match_the_full_stride(compiled):
    cm = compiled("extended_slip_biped")
    solver = OrbitSolver(cm, "RP")
    orbit = solve_gait(cm, "RP")
    fl = floquet(solver, orbit)
    assert fl.full_stride is not None
    assert np.allclose(fl.full_stride, fl.multipliers ** 2, atol=1e-12)
    prob = solver.problem_of(orbit)
    p = orbit.param_vector(cm.model)
    first, second = Simulator(cm, solver.pattern), Simulator(cm, mirrored(solver.pattern))

    def full_stride(z):
        return second.stride(first.stride(prob.start_state(z, p), p).end, p).end[
            prob.free_section]

    M_full = central_differences(full_stride, np.array(orbit.unknowns)[prob.i_z], 1e-5)
    assert np.max(np.abs(M_full - fl.monodromy @ fl.monodromy)) < 1e-6
    assert np.max(np.abs(_sorted(np.linalg.eigvals(M_full)) - _sorted(fl.full_stride))) < 1e-6
    d = fl.to_dict()
    assert len(d["full_stride_multipliers"]) == len(d["multipliers"])


def test_forward_tied_orbit_with_foot_masses_has_a_kink_and_says_so(compiled):
    """nc_biped's forward tied gait (G2): which foot lands first changes the stride map's
    first-order response (one-sided derivatives along an antisymmetric direction differ), so
    no antisymmetric multipliers exist; the analysis reports the symmetric ones and the reason,
    and an undetermined verdict is never 'stable'."""
    cm = compiled("nc_biped")
    solver = OrbitSolver(cm, "G2")
    orbit = solve_gait(cm, "G2")
    fl = floquet(solver, orbit)
    assert "not differentiable" in fl.note
    assert set(fl.symmetry) == {"symmetric"} and fl.stable in (None, False)
    prob, U, z, p, S, a = _antisymmetric_direction(solver, orbit, 1.0)
    P = UntiedStrideMap(cm, prob.pattern, U.prob)
    h = 1e-4
    right = (P(z + h * a, p) - P(z, p)) / h
    left = (P(z, p) - P(z - h * a, p)) / h
    assert np.max(np.abs(right - left)) > 0.1       # a kink, not an O(h) difference


def test_which_split_events_of_nc_biped_g2_do_not_commute(compiled):
    """Reversing one split pair at a time: the touchdowns commute to first order, the thrust
    switches (one leg's rest-length change alters the other's compression rate) do not."""
    from slipgen.floquet import implicit_monodromy
    from slipgen.symmetry import Embedding

    cm = compiled("nc_biped")
    solver = OrbitSolver(cm, "G2")
    orbit = solve_gait(cm, "G2")
    prob = solver.problem_of(orbit)
    p = orbit.param_vector(cm.model)

    def monodromy(orders):
        E = Embedding.untie(prob, orders)
        w = E.unknowns(orbit.unknowns, p)
        _, _, JG, JZ = (np.array(a, float) for a in E.prob.stride_map_function(w, p))
        return implicit_monodromy(E.prob, JG, JZ)

    base = monodromy(None)
    names = [e.name for e in prob.pattern.events]
    td, thrust = names.index("TD_RL"), names.index("Thrust_RL")
    assert np.max(np.abs(monodromy({td: ("L", "R")}) - base)) < 1e-8
    assert np.max(np.abs(monodromy({thrust: ("L", "R")}) - base)) > 0.1
