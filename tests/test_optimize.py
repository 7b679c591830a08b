"""The optimisation backend: IPOPT on the shooting system against independent routes."""
import json

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from slipgen.cli import main
from slipgen.continuation import continue_gait
from slipgen.energetics import orbit_energetics
from slipgen.optimize import Constraint, optimize_gait, stride_expressions
from slipgen.orbit import orbit_solver, solve_gait

FIX = {"dx": 2.0}


def _cot_along_family(cm):
    """psi(alpha_0) = d CoT / d alpha_0 along nc_hopper's G2 family at dx = 2 (implicit
    differentiation: the family's tangent is the null vector of the shooting Jacobian), and
    a solve at a given alpha_0 from a neighbouring orbit."""
    solver = orbit_solver(cm, "G2", free_params=("alpha_0",))
    state = {}

    def solve_at(a, near):
        prob = solver.problem_of(near)
        p = near.param_vector(cm.model)
        w0 = np.array(near.unknowns, float)
        w0[prob.i_u.start + prob.free.index("alpha_0")] = a
        return solver.solve(w0, prob, p, {**FIX, "alpha_0": a}), prob, p

    def psi(orbit, prob, p):
        G = prob.expressions()
        if "grad" not in state:
            cot = stride_expressions(prob)["cost_of_transport"]
            state["grad"] = ca.Function("g", [G["w"], G["pf"]], [cot, ca.gradient(cot, G["w"])])
        w = np.array(orbit.unknowns, float)
        _, J = solver.residual(prob, ["dx"])(w, p, [2.0])
        t = np.linalg.svd(np.asarray(J))[2][-1]            # tangent of the family
        cot, grad = (np.asarray(a).ravel() for a in state["grad"](w, p))
        ia = prob.i_u.start + prob.free.index("alpha_0")
        return float(grad @ t / t[ia]), float(cot[0])

    return solver, solve_at, psi


def test_one_parameter_optimum_equals_the_continuation_extremum(compiled):
    """Minimum cost of transport of nc_hopper's G2 at dx = 2 over the hip spring's rest angle
    alpha_0: IPOPT's optimum equals the extremum on the family continued in alpha_0 (where the
    derivative of CoT along the branch vanishes, bracketed on the continuation's points and
    located by Brent on Newton solves) to 1e-6; KKT residual below 1e-8."""
    cm = compiled("nc_hopper")
    res = optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["alpha_0"], FIX,
                        floquet=False)[0]
    opt = res["optimization"]
    assert opt["status"] == "Solve_Succeeded" and opt["kkt_residual"] < 1e-8
    a_opt = opt["free"]["alpha_0"]
    # continuation in alpha_0, then the zero of dCoT/dalpha_0 between two of its points
    br = continue_gait(cm, "G2", "alpha_0", -0.02, 0.02, fixes=FIX, ds=0.005, ds_max=0.01,
                       max_points=30)[0]
    solver, solve_at, psi = _cot_along_family(cm)
    vals = []
    for o in br.points:
        prob = solver.problem_of(o)
        vals.append((o.params["alpha_0"], psi(o, prob, o.param_vector(cm.model))[0], o))
    vals.sort(key=lambda v: v[0])
    k = next(i for i in range(len(vals) - 1) if vals[i][1] < 0 < vals[i + 1][1])
    near = vals[k][2]

    def dcot(a):
        o, prob, p = solve_at(a, near)
        return psi(o, prob, p)[0]

    a_cont = brentq(dcot, vals[k][0], vals[k + 1][0], xtol=1e-13)
    assert abs(a_opt - a_cont) < 1e-6, (a_opt, a_cont)
    print(f"alpha_0: IPOPT {a_opt:.12g}, continuation {a_cont:.12g}")
    o, prob, p = solve_at(a_cont, near)
    # the same objective to the shooting mesh's accuracy (continuation re-meshes)
    assert abs(psi(o, prob, p)[1] - opt["value"]) < 1e-9
    # the orbit file's own ledger agrees with the program's cost of transport
    assert abs(res["energetics"]["cost_of_transport"] - opt["value"]) < 1e-8


def test_cma_es_agrees_and_needs_far_more_stride_evaluations(compiled):
    """CMA-ES on the same objective (each evaluation a Newton solve and the event-based
    ledger) reaches the same alpha_0; IPOPT uses far fewer stride-map evaluations (9.6x in the
    benchmark run; the CMA-ES count moves with Newton iteration counts, which depend on the
    process's history, so the test asks 8x)."""
    import cma

    cm = compiled("nc_hopper")
    opt = optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["alpha_0"], FIX,
                        floquet=False)[0]["optimization"]
    pattern = orbit_solver(cm, "G2").pattern
    count = {"strides": 0}
    seed = solve_gait(cm, "G2", FIX)

    def cot(a):
        o = solve_gait(cm, "G2", FIX, {"alpha_0": float(a[0])}, seed)
        count["strides"] += len(o.stats["residual_history"]) + o.stats["jacobian_evaluations"]
        return orbit_energetics(cm, pattern, o)["cost_of_transport"]

    es = cma.CMAEvolutionStrategy([0.02], 0.01, {"verbose": -9, "seed": 3, "tolfun": 1e-13,
                                                 "tolx": 1e-8, "maxfevals": 400})
    es.optimize(cot)
    a_cma = float(es.result.xbest[0])
    assert abs(a_cma - opt["free"]["alpha_0"]) < 1e-4
    assert abs(es.result.fbest - opt["value"]) < 1e-8
    assert count["strides"] >= 8 * opt["stride_evaluations"]


def test_three_starts_reach_the_same_optimum(compiled):
    cm = compiled("nc_hopper")
    found = []
    for a0 in (-0.04, 0.0, 0.05):
        r = optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["alpha_0"], FIX,
                          params={"alpha_0": a0}, floquet=False)[0]["optimization"]
        assert r["kkt_residual"] < 1e-8
        found.append((r["free"]["alpha_0"], r["value"]))
    a = np.array(found)
    # each start has its own shooting mesh: the optima agree to its accuracy
    assert np.ptp(a[:, 0]) < 1e-7 and np.ptp(a[:, 1]) < 1e-9


def test_contact_force_condition_binds_where_the_free_optimum_is_unphysical(compiled):
    """The stiffest hip spring for nc_hopper's G2 at dx = 2: the optimum sits where the stance
    contact force reaches zero (that condition active, with a multiplier), well inside the
    bound; without the physical conditions the program runs to the bound, to an orbit with
    negative contact force (at the family's fold in k_alpha)."""
    from slipgen.optimize import GaitNLP

    cm = compiled("nc_hopper")
    r = optimize_gait(cm, "G2", "k_alpha", "maximize", ["k_alpha"], FIX,
                      bounds={"k_alpha": (0.0, 3.5)}, floquet=False)[0]
    opt = r["optimization"]
    active = opt["multipliers"]["path_active"]
    assert active and all(a["condition"].startswith("contact force") for a in active)
    assert all(abs(a["value"]) < 1e-8 and a["multiplier"] < 0 for a in active)
    assert opt["kkt_residual"] < 1e-8 and 2.5 < opt["free"]["k_alpha"] < 3.0
    assert not opt["bounds"]["k_alpha"]["active"]
    assert r["resimulation_residual"] < 1e-6
    free = GaitNLP(cm, "G2", "k_alpha", "maximize", ["k_alpha"], [FIX],
                   {"k_alpha": (0.0, 3.5)}, [], physical=False)
    sol = free.solve()
    b = free.blocks[0]
    assert sol["value"] > opt["free"]["k_alpha"] + 0.1
    bad = b.prob.violations(sol["x"], b.pf)
    assert bad and any(n.startswith("contact force") for n, _ in bad)


def test_user_constraint_and_bound_multipliers(compiled):
    """A bound on the thrust binds when maximising speed: its multiplier is reported."""
    cm = compiled("nc_hopper")
    r = optimize_gait(cm, "G2", "dx", "maximize", bounds={"l_thrust": (0.0, 1.0)},
                      floquet=False)[0]
    b = r["optimization"]["bounds"]["l_thrust"]
    assert b["active"] and abs(b["value"] - 1.0) < 1e-9 and r["controls"]["l_thrust"] == \
        pytest.approx(1.0, abs=1e-9)
    r2 = optimize_gait(cm, "G2", "dx", "maximize", constraints=[Constraint("l_thrust", "<=",
                                                                          1.0)],
                       floquet=False)[0]
    c = r2["optimization"]["multipliers"]["user"][0]
    assert c["active"] and r2["apex"]["dx"] == pytest.approx(r["apex"]["dx"], abs=1e-7)


@pytest.mark.parametrize("args,needle", [
    (["--minimize", "speeed"], "unknown quantity 'speeed'"),
    (["--minimize", "cost_of_transport", "--free", "dx"], "a state is not a design variable"),
    (["--minimize", "cost_of_transport", "--free", "k_l", "--bound", "k_l=20:10"],
     "infeasible"),
    (["--minimize", "cost_of_transport", "--free", "k_l", "--bound", "k_l=5:20",
      "--fix", "k_l=30"], "outside its bound"),
    (["--minimize", "k_l"], "free it with --free k_l"),
    (["--minimize", "dx", "--maximize", "dx"], "exactly one of"),
    (["--minimize", "dx", "--constraint", "dx<3x"], "expected QUANTITY<=V"),
    (["--minimize", "dx", "--fix", "q=1"], "cannot fix 'q'"),
    (["--minimize", "dx", "--fix", "k_l=1"], "free it with --free k_l"),
    (["--minimize", "dx", "--fix", "y=nan"], "not a finite number"),
    (["--minimize", "dx", "--out", "/etc/passwd/x.json"], "cannot write"),
])
def test_bad_input_one_line_exit_2(args, needle, capsys):
    code = main(["optimize", "nc_hopper", "--gait", "G2", "--fix", "dx=2"] + args)
    out, err = capsys.readouterr()
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1 and not out


def test_non_convergence_exit_1_with_ipopt_status(tmp_path, capsys):
    out = tmp_path / "o.json"
    code = main(["optimize", "nc_hopper", "--gait", "G2", "--maximize", "dx", "--max-iter", "2",
                 "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 1 and "Maximum_Iterations_Exceeded" in err and not out.exists()
    assert len(err.strip().splitlines()) == 1


def test_cli_writes_an_orbit_file_with_multipliers(tmp_path, capsys):
    out = tmp_path / "opt.json"
    code = main(["optimize", "nc_hopper", "--gait", "G2", "--minimize", "cost_of_transport",
                 "--free", "alpha_0", "--fix", "dx=2", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0 and "KKT residual" in text
    d = json.loads(out.read_text())
    assert d["schema"] == "slipgen.orbit/1" and d["optimization"]["kkt_residual"] < 1e-8
    assert "fix dx" in d["optimization"]["multipliers"]["equality"]
    # the optimum is an ordinary orbit file: solve accepts it as a seed
    code = main(["solve", "nc_hopper", "--gait", "G2", "--seed", str(out), "--fix", "dx=2",
                 "--set", f"alpha_0={d['params']['alpha_0']}", "--json"])
    again = json.loads(capsys.readouterr().out)
    assert code == 0 and again["stats"]["iterations"] <= 1


def test_a_design_shared_by_several_orbits(compiled):
    """One alpha_0 for G2 at dx = 1.5, 2, 2.5 (one shooting block per orbit): the mean cost
    of transport, from the orbits' own event-based ledgers at neighbouring alpha_0, is least
    at the program's optimum."""
    cm = compiled("nc_hopper")
    speeds = [1.5, 2.0, 2.5]
    res = optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["alpha_0"],
                        [{"dx": v} for v in speeds], floquet=False)
    assert len(res) == 3 and res[0]["optimization"]["kkt_residual"] < 1e-8
    a = res[0]["optimization"]["free"]["alpha_0"]
    assert all(r["params"]["alpha_0"] == a for r in res)
    assert [r["apex"]["dx"] for r in res] == pytest.approx(speeds, abs=1e-9)
    pattern = orbit_solver(cm, "G2").pattern
    seeds = {v: solve_gait(cm, "G2", {"dx": v}) for v in speeds}

    def mean_cot(alpha):
        return np.mean([orbit_energetics(cm, pattern, solve_gait(
            cm, "G2", {"dx": v}, {"alpha_0": alpha}, seeds[v]))["cost_of_transport"]
            for v in speeds])

    best = mean_cot(a)
    assert best == pytest.approx(res[0]["optimization"]["program_value"], abs=1e-8)
    assert best < mean_cot(a - 2e-3) and best < mean_cot(a + 2e-3)


def test_optimize_batch_job_sweeps_the_speed(tmp_path, capsys):
    jobs = tmp_path / "jobs.toml"
    jobs.write_text('''
[[jobs]]
command = "optimize"
model = "nc_hopper"
gait = "G2"
minimize = "cost_of_transport"
free = ["alpha_0"]
bound = { alpha_0 = [-0.1, 0.1] }
[jobs.sweep]
"fix.dx" = [1.5, 2.0]
''')
    code = main(["batch", str(jobs), "--out", str(tmp_path / "runs"), "--workers", "1",
                 "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and summary["counts"]["done"] == 2
    files = sorted((tmp_path / "runs" / "jobs").glob("*.json"))
    res = [json.loads(f.read_text()) for f in files]
    cots = sorted((r["apex"]["dx"], r["optimization"]["value"]) for r in res)
    assert cots[0][0] == pytest.approx(1.5) and cots[1][0] == pytest.approx(2.0)
    assert all(r["optimization"]["kkt_residual"] < 1e-8 for r in res)
    bad = tmp_path / "bad.toml"
    bad.write_text(jobs.read_text().replace('minimize = "cost_of_transport"',
                                            'minimize = "speeed"'))
    code = main(["batch", str(bad), "--out", str(tmp_path / "r2")])
    err = capsys.readouterr().err
    assert code == 2 and "unknown quantity 'speeed'" in err


def test_peak_contact_force_constraint_binds(compiled):
    """Cheapest G2 at dx = 2 over the leg stiffness with the peak vertical contact force at
    most 7 m g: the cost falls with k_l, the force rises, so the optimum sits on the force
    bound, inside k_l's box; a dense event-based stride confirms the peak."""
    from slipgen.simulate import simulate_strides

    cm = compiled("nc_hopper")
    r = optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["k_l"], FIX,
                      bounds={"k_l": (5.0, 40.0)},
                      constraints=[Constraint("peak_contact_force", "<=", 7.0)],
                      floquet=False)[0]
    opt = r["optimization"]
    assert opt["kkt_residual"] < 1e-8 and 5.5 < opt["free"]["k_l"] < 39.0
    assert any(c["active"] and c["multiplier"] > 0 for c in opt["multipliers"]["user"])
    m = cm.model
    orbit_p = np.array([{**r["params"], **r["controls"]}[n] for n in m.param_names])
    x0 = np.array([r["apex"][n] for n in m.state_names])
    pattern = orbit_solver(cm, "G2").pattern
    st = simulate_strides(cm, pattern, x0, orbit_p, 1, max_step=r["period"] / 4000)[0]
    peak = 0.0
    for x, k in zip(st.states, st.modes):
        ph = pattern.phases[k]
        if ph.contact:
            c, s = ph.flags(m.leg_names)
            lam = cm.call("contact_force_" + "".join("1" if v else "0" for v in c), x, orbit_p, s)
            peak = max(peak, float(lam[1]))
    assert abs(peak - 7.0) < 7e-3
