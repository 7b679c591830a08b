"""Periodic orbits: every shipped gait solves and re-simulates periodic; Floquet two ways."""
import numpy as np
import pytest
import scipy.linalg

from slipgen.errors import ModelError, SolveError
from slipgen.floquet import floquet, monodromy_exact, monodromy_fd
from slipgen.orbit import OrbitSolver, solve_gait

from conftest import MODEL_NAMES

SHIPPED = [(name, gait) for name in MODEL_NAMES
           for gait in __import__("slipgen.model", fromlist=["load_model"]).load_model(name).gaits]


@pytest.fixture(scope="module")
def orbits(compiled):
    cache = {}

    def get(name, gait):
        if (name, gait) not in cache:
            cm = compiled(name)
            cache[(name, gait)] = (cm, OrbitSolver(cm, gait), solve_gait(cm, gait))
        return cache[(name, gait)]

    return get


@pytest.mark.parametrize("name,gait", SHIPPED)
def test_shipped_gait_solves_and_resimulates_periodic(name, gait, orbits):
    cm, solver, orbit = orbits(name, gait)
    assert orbit.stats["converged"]
    assert orbit.residual < 1e-9
    assert all(e["time"] > 0 for e in orbit.events)
    assert solver.resimulate(orbit, tol=1e-13) < 1e-8


@pytest.mark.parametrize("name,gait", SHIPPED)
def test_exact_and_fd_multipliers_agree(name, gait, orbits):
    cm, solver, orbit = orbits(name, gait)
    ex = floquet(solver, orbit, "exact")
    fd = floquet(solver, orbit, "fd", step=1e-6)
    # FD error ~ h^2 |P'''| + eps_int / h: about 1e-6 here
    assert np.abs(ex.monodromy - fd.monodromy).max() < 1e-5 * (1 + np.abs(ex.monodromy).max())
    # first-order eigenvalue perturbation: |d mu_i| <= kappa_i ||dM||, kappa_i = 1/|y_i^H x_i|
    w, vl, vr = scipy.linalg.eig(ex.monodromy, left=True)
    kappa = 1 / np.abs(np.sum(vl.conj() * vr, axis=0))
    dM = np.linalg.norm(ex.monodromy - fd.monodromy, 2)
    for mu, k in zip(w, kappa):
        if np.isfinite(k) and k < 1e6:
            assert np.min(np.abs(fd.multipliers - mu)) <= 10 * k * dM + 1e-12
    assert ex.stable == fd.stable


def test_exact_monodromy_equals_tight_fd_of_the_shooting_solution(orbits):
    """Against a tighter reference: FD of the event-based map at 1e-13 with Richardson."""
    cm, solver, orbit = orbits("nc_hopper", "HP")
    ex = monodromy_exact(solver, orbit)
    h = 1e-4
    m1 = monodromy_fd(solver, orbit, step=h, tol=1e-13)
    m2 = monodromy_fd(solver, orbit, step=h / 2, tol=1e-13)
    ref = (4 * m2 - m1) / 3
    assert np.abs(ex - ref).max() < 1e-7 * (1 + np.abs(ref).max())


def test_exact_monodromy_equals_central_differences_of_the_scipy_stride_map(orbits):
    """Independent check: thesis eq. (2.6) on the reference simulator (solve_ivp on the
    lambdified sympy equations) against the exact monodromy from the compiled shooting graph."""
    from slipgen.orbit import gait_pattern
    from slipgen.reference import ReferenceModel, ReferenceSimulator, monodromy_central

    cm, solver, orbit = orbits("nc_hopper", "HP")
    m = cm.model
    prob = solver.problem_of(orbit)
    ref = ReferenceSimulator(ReferenceModel(m), gait_pattern(m, "HP"), 1e-12, 1e-12)
    M_fd = monodromy_central(ref, prob.free_section, orbit.apex_vector(m),
                             orbit.param_vector(m), 1e-5, prob.swap)
    M_ex = monodromy_exact(solver, orbit)
    assert np.abs(M_fd - M_ex).max() < 1e-7 * (1 + np.abs(M_ex).max())   # FD error ~2e-9


def test_conservative_gait_has_trivial_unit_multiplier(orbits):
    _, solver, orbit = orbits("extended_slip_hopper", "HP")
    fl = floquet(solver, orbit, "exact")
    i = fl.labels.index("trivial: energy")
    assert abs(fl.multipliers[i] - 1) < 1e-8


def test_nonconservative_hp_has_no_unit_multiplier_with_thrust_held(orbits):
    """Holding l_thrust fixed isolates the orbit: no multiplier at +1 (thesis 3.5.1 could not)."""
    _, solver, orbit = orbits("nc_hopper", "HP")
    fl = floquet(solver, orbit, "exact")
    assert np.min(np.abs(fl.multipliers - 1)) > 1e-2
    assert "trivial: energy" not in fl.labels


def test_slip_textbook_running_fixed_point_is_stable(orbits):
    """Seyfarth et al. 2003 (Fig. 6): m = 80 kg, l0 = 1 m, k = 20 kN/m, angle of attack 68 deg,
    energy of vx = 5 m/s at 1 m apex height: the apex return map has a stable fixed point.
    Its apex height is just below 1 m (the return map crosses the diagonal there)."""
    cm, solver, orbit = orbits("slip", "run")
    assert orbit.energy == pytest.approx(80 * 9.81 * 1.0 + 0.5 * 80 * 25, rel=1e-9)
    assert 0.9 < orbit.apex["y"] < 1.0
    fl = floquet(solver, orbit, "exact")
    nontrivial = [m for m, l in zip(fl.multipliers, fl.labels) if not l]
    assert len(nontrivial) == 1 and abs(nontrivial[0]) < 1
    assert fl.stable
    # the event-based return map converges to the same apex height
    from slipgen.simulate import Simulator
    x = orbit.apex_vector(cm.model)
    x[1] += 0.02
    x[4] = np.sqrt(2 * (orbit.energy - 80 * 9.81 * x[1]) / 80)
    sim = Simulator(cm, solver.pattern)
    for _ in range(12):
        x = sim.stride(x, orbit.param_vector(cm.model)).end
    assert abs(x[1] - orbit.apex["y"]) < 1e-6


def test_solve_reports_failure_with_residual_and_iterations(compiled):
    cm = compiled("nc_hopper")
    for fix in ({"y": 0.3}, {"l_thrust": -0.5}):      # impossible: no such hopping orbit
        with pytest.raises(SolveError) as e:
            solve_gait(cm, "HP", fixes=fix)
        msg = str(e.value)
        assert "did not converge" in msg and "residual" in msg and "iterations" in msg
    with pytest.raises(SolveError, match="leg length leg in phase 2"):
        solve_gait(cm, "HP", fixes={"y": 30.0})        # converges through a negative leg length
    with pytest.raises(ModelError, match="needs exactly 1 --fix"):
        solve_gait(cm, "HP", fixes={"y": 1.5, "dx": 0.0})


def test_solve_from_neighbour_is_fast_and_consistent(orbits, compiled):
    cm, solver, orbit = orbits("nc_hopper", "HP")
    o2 = solve_gait(cm, "HP", fixes={"y": 1.52}, seed=orbit)
    assert o2.stats["jacobian_evaluations"] <= 1 and o2.stats["iterations"] <= 12
    assert o2.apex["y"] == pytest.approx(1.52, abs=1e-12)
    assert o2.controls["l_thrust"] > orbit.controls["l_thrust"]   # higher hop needs more thrust
    # the record comes from the summary the last Newton step evaluated along with R: it must
    # equal a fresh evaluation at the returned unknowns
    from slipgen.orbit import orbit_solver
    prob = orbit_solver(cm, "HP").problem_of(o2)
    w, p = np.array(o2.unknowns), o2.param_vector(cm.model)
    _, summary = prob.summary_function
    margins, energy, guards, periodic, x0 = summary(w, p)
    assert o2.energy == energy and o2.residual == np.max(np.abs(periodic))
    assert [o2.apex[n] for n in cm.model.state_names] == list(x0)


def test_a_solve_calibrates_its_event_based_simulators_once(compiled, monkeypatch):
    """A solve from the seed simulates the seed's stride and the orbit's accuracy check: the
    check's simulator (same scheme and tolerance) starts from the step sizes the seed's stride
    calibrated instead of calibrating again, and the orbit still meets its mesh accuracy."""
    from slipgen import simulate
    from slipgen.orbit import orbit_solver

    cm = compiled("nc_hopper")
    orbit_solver(cm, "HP").forget()
    starts = []
    stride = simulate.Simulator._stride

    def counted(self, x0, p):
        starts.append(len(self._h) == len(self.pattern.phases))    # calibrated at its start
        return stride(self, x0, p)
    monkeypatch.setattr(simulate.Simulator, "_stride", counted)
    o = solve_gait(cm, "HP", fixes={"y": 1.45})
    assert len(starts) >= 2 and starts.count(False) == 1
    assert o.stats["mesh_error"] < 1e-9


def test_two_stage_transfer_from_passive_gait(compiled):
    """Thesis 3.5.1: passive extended-SLIP HP -> nc_hopper HP by holding the shared states,
    fitting l, dl, l_thrust first, then freeing everything."""
    from slipgen.orbit import transfer_from_passive

    passive = solve_gait(compiled("extended_slip_hopper"), "HP", {"y": 1.4})
    cm = compiled("nc_hopper")
    orbit, stage1 = transfer_from_passive(cm, "HP", passive)
    assert stage1["held"] == ["y", "alpha", "dx", "dalpha"]
    assert orbit.apex["y"] == pytest.approx(1.4) and orbit.controls["l_thrust"] > 0
    direct = solve_gait(cm, "HP", {"y": 1.4})
    assert orbit.controls["l_thrust"] == pytest.approx(direct.controls["l_thrust"], abs=1e-9)
