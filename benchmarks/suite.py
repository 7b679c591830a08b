"""The benchmark sections. Each returns (title, header, rows, note)."""
from __future__ import annotations

import tempfile
import os
import time
from pathlib import Path

import casadi as ca
import numpy as np

from slipgen.codegen import CompiledModel, compile_model
from slipgen.floquet import floquet, monodromy_exact, monodromy_fd
from slipgen.model import available_models, load_model
from slipgen.orbit import OrbitSolver, apex_state, gait_pattern, orbit_solver, solve_gait
from slipgen.reference import (ReferenceModel, ReferenceSimulator, fsolve_orbit,
                               monodromy_central)
from slipgen.simulate import Simulator

from .__main__ import best

START = {  # an apex state and controls per model for RHS and stride timings
    "nc_hopper": ("HP", {"y": 1.4}, {"l_thrust": 0.2}),
    "nc_biped": ("RP", {"y": 1.3}, {"l_thrust": 0.1}),
    "extended_slip_hopper": ("HP", {"y": 1.2}, {}),
    "extended_slip_biped": ("RP", {"y": 1.1}, {}),
    "slip": ("run", {"y": 1.0, "dx": 5.0, "alpha": 0.383972435}, {}),
}


SEVEN_DOF = Path(__file__).resolve().parent.parent / "tests" / "models" / "quad7.py"


def codegen_section(quick: bool):
    names = ["slip", "nc_hopper"] if quick else sorted(available_models()) + [str(SEVEN_DOF)]
    rows = []
    total = 0.0
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            m = load_model(name)
            t0 = time.perf_counter()
            cm = CompiledModel(m, directory=Path(d))
            cold = time.perf_counter() - t0
            total += cold
            t1 = time.perf_counter()
            CompiledModel(m, directory=Path(d))
            warm = time.perf_counter() - t1
            tm = cm.timings
            size = sum(f.stat().st_size for f in Path(d).glob(f"{m.name}_*.c")) / 1e6
            label = m.name + (" (tests/models)" if name.endswith(".py") else "")
            rows.append([label, m.nq, f"{size:.2f}", f"{tm['derive']:.2f}", f"{tm['emit']:.2f}",
                         f"{tm['compile']:.2f}", f"{cold:.2f}", f"{warm * 1e3:.1f}"])
    rows.append(["**all**", "", "", "", "", "", f"{total:.2f}", ""])
    return ("Code generation (cold, fresh cache; warm = load from cache)",
            ["model", "dof", "C MB", "derive s", "emit s", "compile s", "cold total s",
             "warm load ms"], rows,
            "The model library alone (the phase flows and RK steps are built on first use). "
            "quad7 is a 7-dof planar quadruped (pitching trunk, two legs with feet) kept under "
            "tests/models for this row. Goals (issue 18): every shipped model at most 8 s, a "
            "7-dof model at most 10 s; warm load well under 1 s.")


def _wall(cmd: list[str], repeat: int, env: dict | None = None) -> float:
    import subprocess

    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=env)
        ts.append(time.perf_counter() - t0)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()[-200:]}")
    return min(ts)


def startup_section(quick: bool):
    """Whole-process wall time of short commands on a cached model against bare Python with
    numpy and casadi imported."""
    import subprocess
    import sys

    exe = sys.executable
    cli = [exe, "-m", "slipgen.cli"]
    n = 3 if quick else 7
    solve = cli + ["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5"]
    cont = cli + ["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.3", "--to", "y=3.0"]
    # Python's own bytecode cache as on a default install (with PYTHONDONTWRITEBYTECODE in the
    # environment, slipgen's modules, installed editable, are compiled from source every run)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    for c in (solve, cont):       # warm the caches (libraries, descriptions, bytecode)
        subprocess.run(c, capture_output=True, env=env)
    probe = ("import sys, runpy; sys.argv = ['slipgen', 'solve', 'nc_hopper', '--gait', 'HP', "
             "'--fix', 'y=1.5']\ntry:\n runpy.run_module('slipgen.cli', run_name='__main__')\n"
             "except SystemExit:\n pass\nprint('sympy' in sys.modules, file=sys.stderr)")
    sympy_loaded = subprocess.run([exe, "-c", probe], capture_output=True, text=True,
                                  env=env).stderr.strip().splitlines()[-1]
    base = _wall([exe, "-c", "import numpy, casadi"], n, env)
    rows = [["python -c \"import numpy, casadi\"", f"{base * 1e3:.0f}", "1.00"]]
    for label, c in (("slipgen solve nc_hopper --gait HP --fix y=1.5", solve),
                     ("slipgen continue nc_hopper --gait HP --from y=1.3 --to y=3.0", cont)):
        t = _wall(c, n, env)
        rows.append([label, f"{t * 1e3:.0f}", f"{t / base:.2f}"])
    return ("Start-up: whole-process wall time on a cached model",
            ["command", "wall ms", "/ bare numpy + casadi"], rows,
            f"Best of {n}. A cached model's description is read from the cache (no sympy, the "
            f"model file is not executed; sympy imported by the solve: {sympy_loaded}). "
            "Python's bytecode cache on, as on a default install (an earlier run with "
            "PYTHONDONTWRITEBYTECODE=1 inherited from the shell, slipgen's modules compiled "
            "from source in every process, measured 2.03x). "
            "Goal (issue 18): a warm solve at most 2x bare Python with numpy and casadi.")


PEER_POINTS = 74     # the peer's points over Raff & Remy's branch (issue 18)


def continuation_cost_section(quick: bool):
    """ms per continuation point on the two branches of issue 18 (wall and CPU)."""
    from slipgen import jobs

    cases = [("extended_slip_hopper", "HP", 1.01, 2.0, {"k": 40.0, "omega_sq": 5.0},
              "Raff & Remy's SLIP, k = 40, omega^2 = 5", 290.0),
             ("nc_hopper", "HP", 1.3, 3.0, {}, "nc_hopper HP", None)]
    rows = []
    for name, gait, a, b, params, label, peer in cases:
        cm = compile_model(load_model(name))
        run = lambda: jobs.continue_(cm, gait, "y", a, b, params=params)   # noqa: E731
        br = run()[0][0]
        wall, cpu = np.inf, np.inf
        for _ in range(1 if quick else 5):
            t0, c0 = time.perf_counter(), time.process_time()
            br = run()[0][0]
            wall = min(wall, time.perf_counter() - t0)
            cpu = min(cpu, time.process_time() - c0)
        k = len(br.points)
        rows.append([f"{label}, y {a} -> {b}", k, len(br.special_points),
                     f"{wall * 1e3:.1f}", f"{wall / k * 1e3:.2f}", f"{cpu / k * 1e3:.2f}",
                     f"{peer / (wall / k * 1e3):.0f}x" if peer else "-",
                     f"{PEER_POINTS * peer / (wall * 1e3):.0f}x" if peer else "-"])
    return ("Continuation cost per point (the whole run, start solve included, over its points)",
            ["branch", "points", "special points", "wall ms (branch)", "wall ms / point",
             "CPU ms / point", "vs the peer's 290 ms / point",
             f"vs the peer's branch ({PEER_POINTS} x 290 ms)"], rows,
            "Best of 5 runs after one that builds the functions (`continue` defaults: exact "
            "multipliers, test functions, location of special points, the mesh-accuracy check "
            "at every point). The peer: ConservativeHybridDynamicalSystems in Octave on the same "
            f"branch, 290 ms per point over {PEER_POINTS} points (issue 18). Per point counts "
            "the special points' location in the branch's points (fewer points over the same "
            "branch cost more each); the last column compares whole branches. Goals: at most "
            "2.9 ms and 1.5 ms per point.")


def pantograph_section(quick: bool):
    """The stiff pantograph: a solve from its seed and from a neighbour, and continuation."""
    from slipgen.continuation import continue_gait

    cm = compile_model(load_model("pantograph"))
    solve_gait(cm, "HP")
    t_seed = best(lambda: solve_gait(cm, "HP"), 3)
    seed = solve_gait(cm, "HP")
    y0 = seed.apex["y"]
    solve_gait(cm, "HP", {"y": y0 * 1.01}, seed=seed)
    t_nb = best(lambda: solve_gait(cm, "HP", {"y": y0 * 1.01}, seed=seed), 3)
    o = solve_gait(cm, "HP")
    prob = orbit_solver(cm, "HP").problem_of(o)
    steps = sum(a * b for a, b in zip(prob.disc.segments, prob.disc.steps))
    continue_gait(cm, "HP", "y", y0, y0 * 1.05, max_points=3)
    t0 = time.perf_counter()
    br = continue_gait(cm, "HP", "y", y0, y0 * 1.3, max_points=10 if quick else 30)[0]
    dt = time.perf_counter() - t0
    rows = [["solve from its seed", f"{t_seed * 1e3:.0f}", steps],
            [f"solve from a neighbour (y {y0:g} -> {y0 * 1.01:.4g})", f"{t_nb * 1e3:.0f}", steps],
            [f"continuation, {len(br.points)} points", f"{dt / len(br.points) * 1e3:.0f} per point "
             f"({len(br.points) / dt:.1f} points/s)", "-"]]
    return ("Pantograph (stiff damped foot mode) HP",
            ["what", "ms", "RK steps per stride"], rows,
            "The flight phases (stiff damped foot mode) by implicit Radau IIA steps in the "
            "shooting graph, the one after liftoff with a graded start; the stance phases by "
            "DOP853 (README, Limitations). Goals (issue 18): solve from the seed at most 20 ms, "
            "from a neighbour at most 10 ms, >= 50 points/s.")


def optlevel_section(quick: bool):
    levels = ["-O0", "-O1"] if quick else ["-O0", "-O1", "-O2", "-O3"]
    names = ["nc_hopper"] if quick else ["nc_hopper", "nc_biped"]
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for name in names:
            m = load_model(name)
            for lev in levels:
                cm = CompiledModel(m, {"cflags": ["-fPIC", "-shared", lev],
                                       "library_cflags": [lev]}, directory=Path(d))
                ev = _jac_eval_time(cm)
                rows.append([name, lev, f"{cm.timings['compile']:.2f}", f"{ev * 1e6:.2f}"])
    return ("Compiler optimisation level",
            ["model", "flag", "compile s", "dynamics Jacobian eval us"], rows,
            "Jacobian of the dynamics in stance, evaluated 2000 times inside one CasADi map.")


def _jac_eval_time(cm, n=2000):
    m = cm.model
    L = len(m.legs)
    X = ca.MX.sym("x", m.nx)
    P = ca.MX.sym("p", len(m.params))
    J = ca.Function("J", [X, P], [cm.mode("dfdx", [1.0] * L)(X, P, [0.0] * L)])
    Jm = J.map(n)
    rng = np.random.default_rng(0)
    x = np.tile(apex_state(m, {"y": 0.9}, cm.params())[:, None], (1, n))
    x += 0.01 * rng.standard_normal(x.shape)
    p = np.tile(cm.params()[:, None], (1, n))
    Jm(x, p)
    return best(lambda: Jm(x, p), 3) / n


def rhs_section(quick: bool):
    names = ["nc_hopper"] if quick else list(START)
    rows = []
    for name in names:
        cm = compile_model(load_model(name))
        m = cm.model
        L = len(m.legs)
        n = 2000
        p = cm.params(START[name][2])
        x0 = apex_state(m, START[name][1], p)
        X = np.tile(x0[:, None], (1, n)) + 1e-3 * np.random.default_rng(1).standard_normal(
            (m.nx, n))
        c, s = [1.0] * L, [0.0] * L
        fC = cm.mode("dynamics", c).map(n)
        fS = cm.symbolic.mode("dynamics", c).map(n)
        fC(X, p, s)
        fS(X, p, s)
        tC = best(lambda: fC(X, p, s), 3) / n
        tS = best(lambda: fS(X, p, s), 3) / n
        ref = ReferenceModel(m)
        k = 200
        tN = best(lambda: [ref.dynamics(X[:, i], p, c, s) for i in range(k)], 3) / k
        tP = best(lambda: cm.mode("dynamics", c)(x0, p, s), 3, 200)
        rows.append([name, f"{tC * 1e6:.2f}", f"{tS * 1e6:.2f}", f"{tN * 1e6:.1f}",
                     f"{tP * 1e6:.1f}", f"{tN / tC:.0f}x", f"{tS / tC:.1f}x"])
    return ("Right-hand side (stance dynamics incl. contact KKT solve), per evaluation",
            ["model", "compiled C us", "CasADi SX VM us", "sympy-lambdified numpy us",
             "one Python-level call us", "numpy / C", "SX VM / C"], rows,
            "C and SX timed inside a CasADi map over 2000 states; numpy in a Python loop, the "
            "way scipy calls a right-hand side.")


def stride_section(quick: bool):
    names = ["nc_hopper"] if quick else list(START)
    rows = []
    for name in names:
        cm = compile_model(load_model(name))
        m = cm.model
        gait, apex, ctrl = START[name]
        pat = gait_pattern(m, gait)
        p = cm.params(ctrl)
        x0 = apex_state(m, apex, p)
        for tol in ([1e-10] if quick else [1e-8, 1e-10, 1e-12]):
            sim = Simulator(cm, pat, tol=tol)
            sim.stride(x0, p)                   # builds the libraries, sets the phase steps
            t_c = best(lambda: sim.stride(x0, p), 10)
            ref = ReferenceSimulator(ReferenceModel(m), pat, rtol=tol, atol=tol)
            t_r = best(lambda: ref.stride(x0, p), 3)
            ode45 = ReferenceSimulator(ReferenceModel(m), pat, rtol=tol, atol=tol, method="RK45")
            t_45 = best(lambda: ode45.stride(x0, p), 1 if quick else 2)
            err = np.abs(sim.stride(x0, p).end - ref.stride(x0, p)[0]).max()
            rows.append([name, f"{tol:.0e}", f"{t_c * 1e3:.2f}", f"{t_r * 1e3:.1f}",
                         f"{t_r / t_c:.0f}x", f"{t_45 * 1e3:.0f}", f"{t_45 / t_c:.0f}x",
                         f"{err:.1e}"])
    return ("One stride, event-based (compiled DOP853 phase flows vs scipy solve_ivp on "
            "lambdified sympy)", ["model", "tolerance", "slipgen ms", "scipy DOP853 ms",
                                  "speed-up", "scipy RK45 ms", "speed-up vs RK45",
                                  "max state difference"], rows,
            "Same tolerance (rtol = atol) and the same event definitions; the state difference "
            "is against scipy DOP853. RK45 is the ode45 scheme the thesis used. Goal "
            "(nc_hopper): at least 50x against DOP853.")


def solve_section(quick: bool):
    """nc_hopper HP from a neighbouring orbit: slipgen vs fsolve on the event-based map."""
    cm = compile_model(load_model("nc_hopper"))
    m = cm.model
    seed = solve_gait(cm, "HP", {"y": 1.50})
    targets = [1.51] if quick else [1.51, 1.55, 2.0]
    rows = []
    solver = orbit_solver(cm, "HP")
    after_seed = dict(solver._jacobians)     # what a solve from the neighbour starts with

    def from_neighbour(y):
        solver._jacobians = dict(after_seed)  # no reuse of the previous timed run's Jacobian
        return solve_gait(cm, "HP", {"y": y}, seed=seed)

    for y in targets:
        from_neighbour(y)                                     # build the functions
        t_s = best(lambda: from_neighbour(y), 50)            # ~1 ms each: a noisy host
        o = from_neighbour(y)
        ref = ReferenceSimulator(ReferenceModel(m), gait_pattern(m, "HP"), 1e-10, 1e-10)
        prob = OrbitSolver(cm, "HP").problem_of(seed)
        iy = m.state_names.index("y")
        x_t = seed.apex_vector(m)
        p = seed.param_vector(m)
        free = [i for i in prob.section if i != iy]
        guess = np.r_[x_t[free], seed.controls["l_thrust"]]
        out = {}

        def baseline():
            out["r"] = fsolve_orbit(ref, prob.section, {iy: y}, x_t, p,
                                    m.param_names.index("l_thrust"), guess)

        t_f = best(baseline, 1 if quick else 3)
        sol, nstrides, ok = out["r"]
        dl = abs(sol[-1] - o.controls["l_thrust"])
        rows.append([f"y 1.50 -> {y}", f"{t_s * 1e3:.1f}", o.stats["iterations"],
                     f"{t_f * 1e3:.0f}", nstrides, f"{t_f / t_s:.0f}x", f"{dl:.1e}",
                     "yes" if ok else "no"])
        if y != targets[0]:
            continue
        # the whole thesis pipeline: the orbit and its stability (exact Floquet against
        # central differences of the event-based stride map, thesis eq. 2.6)
        x_sol = x_t.copy()
        x_sol[iy] = y
        x_sol[free] = sol[:-1]
        p_sol = p.copy()
        p_sol[m.param_names.index("l_thrust")] = sol[-1]
        fl = {}

        def with_floquet():
            fl["o"] = from_neighbour(y)
            fl["f"] = floquet(solver, fl["o"], "exact")

        def baseline_floquet():
            baseline()
            fl["M"] = monodromy_central(ref, prob.free_section, x_sol, p_sol, 1e-5,
                                        prob.swap)

        t_sf = best(with_floquet, 50)
        t_ff = best(baseline_floquet, 1 if quick else 3)
        mu_fd = np.sort(np.abs(np.linalg.eigvals(fl["M"])))[::-1]
        mu_ex = np.sort(np.abs(fl["f"].multipliers))[::-1]
        mu_diff = float(np.max(np.abs(mu_fd - mu_ex)))
        rows.append([f"y 1.50 -> {y}, with Floquet multipliers", f"{t_sf * 1e3:.1f}",
                     o.stats["iterations"], f"{t_ff * 1e3:.0f}",
                     nstrides + 2 * len(prob.free_section), f"{t_ff / t_sf:.0f}x", f"{dl:.1e}",
                     "yes" if ok else "no"])
    return ("Periodic orbit, nc_hopper HP from a neighbouring orbit",
            ["step", "slipgen ms", "Newton its", "fsolve + solve_ivp ms", "strides simulated",
             "speed-up", "|l_thrust difference|", "fsolve converged"], rows,
            "Baseline: the thesis's method done well in Python (event-based solve_ivp at 1e-10, "
            "scipy.optimize.fsolve, warm-started from the same neighbour); best of 50 slipgen "
            "solves, best of 3 fsolve runs. The row with Floquet multipliers adds slipgen's "
            "exact monodromy against central differences of the scipy stride map (thesis eq. "
            f"2.6, step 1e-5, 2n strides); largest difference of the multipliers' moduli "
            f"{mu_diff:.1e}. Goal: >= 300x.")


def monodromy_section(quick: bool, figures: Path):
    cm = compile_model(load_model("nc_hopper"))
    orbit = solve_gait(cm, "HP", {"y": 1.5})
    solver = OrbitSolver(cm, "HP")
    # high-accuracy reference: exact monodromy of a 4x finer discretisation
    fine = OrbitSolver(cm, "HP", step=0.0125)
    o_fine = solve_gait(cm, "HP", {"y": 1.5}, step=0.0125)
    M_ref = monodromy_exact(fine, o_fine)
    monodromy_exact(solver, orbit)
    t_ex = best(lambda: monodromy_exact(solver, orbit), 5)
    M_ex = monodromy_exact(solver, orbit)
    scale = np.abs(M_ref).max()
    err_ex = np.abs(M_ex - M_ref).max() / scale
    steps = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8] if not quick else [1e-3, 1e-5, 1e-7]
    errs, t_fd = [], None
    for h in steps:
        t0 = time.perf_counter()
        M_fd = monodromy_fd(solver, orbit, step=h, tol=1e-12)
        t = time.perf_counter() - t0
        t_fd = t if t_fd is None else min(t_fd, t)
        errs.append(np.abs(M_fd - M_ref).max() / scale)
    rows = [["exact (implicit differentiation)", "-", f"{err_ex:.1e}", f"{t_ex * 1e3:.2f}"]]
    rows += [["central FD (thesis 2.6), strides at tol 1e-12", f"{h:.0e}", f"{e:.1e}",
              f"{t_fd * 1e3:.1f}"] for h, e in zip(steps, errs)]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.loglog(steps, errs, "o-", label="central finite differences")
    ax.axhline(err_ex, color="k", ls="--", label="exact")
    ax.set_xlabel("finite-difference step h")
    ax.set_ylabel("max relative error")
    ax.set_title("nc_hopper HP monodromy, y = 1.5")
    ax.legend()
    fig.tight_layout()
    fig.savefig(figures / "monodromy_error.png", dpi=110)
    plt.close(fig)
    return ("Monodromy (nc_hopper HP, y = 1.5): error against a 4x finer exact reference",
            ["method", "step", "max relative error", "time ms"], rows,
            f"Exact is {t_fd / t_ex:.0f}x faster than one central FD monodromy (2n = 12 "
            "strides). Goal: exact to 1e-9 and no slower than FD. "
            "Figure: benchmarks/figures/monodromy_error.png")


def continuation_section(quick: bool):
    from slipgen.continuation import continue_gait

    cases = [("nc_hopper", "HP", 1.1, 8.78, 20 if quick else 100)]
    if not quick:
        cases.append(("nc_biped", "RP", 1.3, 3.0, 40))
    rows = []
    for name, gait, a, b, n in cases:
        cm = compile_model(load_model(name))
        continue_gait(cm, gait, "y", a, a + 0.01, max_points=3)      # build the functions
        dt = np.inf
        for _ in range(1 if quick else 3):                          # best of 3: a noisy host
            t0 = time.perf_counter()
            br = continue_gait(cm, gait, "y", a, b, max_points=n, ds_max=0.1)[0]
            dt = min(dt, time.perf_counter() - t0)
        k = len(br.points)
        rows.append([f"{name} {gait}", f"y {a} -> {br.values('y')[-1]:.3g}", k, f"{dt:.2f}",
                     f"{k / dt:.1f}", f"{br.stats['newton_iterations'] / k:.1f}",
                     len(br.special_points)])
    return ("Continuation (exact multipliers and test functions at every point)",
            ["branch", "range", "points", "time s", "points/s", "Newton its/point",
             "special points"], rows, "Best of 3 runs. Each point: corrector (Broyden-updated chord Newton), "
            "exact Jacobian, tangent, monodromy and Floquet multipliers, fold / branch-point / "
            "multiplier test functions; special points located by Brent's method. Steps at most "
            "ds = 0.1. Goal: a 100-point nc_hopper HP branch in about 1 s.")


def scaling_section(quick: bool):
    """Residual + Jacobian evaluation of the shooting system against model size and nodes."""
    from slipgen.orbit import orbit_solver

    rows = []
    models = [("nc_hopper", "HP"), ("nc_biped", "HP")] if quick else \
        [("extended_slip_hopper", "HP"), ("nc_hopper", "HP"), ("extended_slip_biped", "RP"),
         ("nc_biped", "RP"), ("pantograph", "HP")]
    for name, gait in models:
        cm = compile_model(load_model(name))
        o = solve_gait(cm, gait)
        s = orbit_solver(cm, gait)
        prob = s.problem_of(o)
        F = s.residual(prob, list(o.fixes))
        w, p = np.array(o.unknowns), o.param_vector(cm.model)
        v = list(o.fixes.values())
        F(w, p, v)
        t = best(lambda: F(w, p, v), 3)
        stages = sum(prob.disc.steps[k] * prob.disc.segments[k] for k in range(prob.P)) * 12
        rows.append([f"{name} {gait}", cm.model.nq, len(cm.model.legs), prob.nw, stages,
                     f"{t * 1e3:.2f}", f"{t / stages * 1e6:.2f}"])
    # shooting nodes: same orbit, more segments per phase
    cm = compile_model(load_model("nc_hopper"))
    o = solve_gait(cm, "HP")
    node_rows, ts, ns = [], [], []
    for segs in ([0.5, 2.0] if quick else [0.5, 2.0, 4.0, 8.0, 16.0]):   # distinct counts
        o2 = solve_gait(cm, "HP", segments=segs)
        s2 = orbit_solver(cm, "HP", segments=segs)
        prob = s2.problem_of(o2)
        F = s2.residual(prob, ["y"])
        w, p = np.array(o2.unknowns), o2.param_vector(cm.model)
        F(w, p, [1.5])
        t = best(lambda: F(w, p, [1.5]), 3)
        ts.append(t)
        ns.append(prob.S)
        node_rows.append([f"nc_hopper HP, {prob.S} segments", 4, 1, prob.nw, "-",
                          f"{t * 1e3:.2f}", "-"])
    slope = np.polyfit(np.log(ns), np.log(ts), 1)[0] if len(ns) > 1 else float("nan")
    return ("Scaling of one residual + exact Jacobian evaluation",
            ["system", "dof", "legs", "unknowns", "RK stages", "time ms", "us per stage"],
            rows + node_rows,
            f"Cost grows with the RK stages (mesh set by the fastest local rate) and with dof "
            f"roughly as the dynamics Jacobian's size; against shooting segments it grows as "
            f"segments^{slope:.2f} (the integration work is the same, only the unknowns grow).")


def batch_section(quick: bool):
    """Throughput of `slipgen batch` with 1 and 2 local workers on the same orbit solves."""
    from slipgen.batch import Job, run_batch

    n = 12 if quick else 40
    ys = np.linspace(1.2, 3.0, n)
    jobs = [Job(i + 1, {"command": "solve", "model": "nc_hopper", "gait": "HP",
                        "fix": {"y": float(y)}}) for i, y in enumerate(ys)]
    runs: dict[int, list] = {1: [], 2: []}
    reps = 1 if quick else 3
    for _ in range(reps):                 # interleaved, best of each: a noisy shared host
        for w in (1, 2):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                s = run_batch(jobs, Path(d), workers=w, progress=False)
                dt = time.perf_counter() - t0
            runs[w].append((s["timing"]["jobs_s"], dt, s))
    rows, rates, per_job = [], {}, {}
    for w in (1, 2):
        tj, dt, s = min(runs[w], key=lambda r: r[0])
        rates[w] = (n / min(r[1] for r in runs[w]), n / tj)
        per_job[w] = np.mean([r["time_s"] for r in s["jobs"]])
        rows.append([w, n, s["counts"]["done"], f"{dt:.2f}", f"{s['timing']['warmup_s']:.2f}",
                     f"{tj:.2f}", f"{n / tj:.1f}", f"{per_job[w] * 1e3:.1f}"])
    slow = per_job[2] / per_job[1]
    return ("Batch throughput (nc_hopper HP solves from the seed, each with exact Floquet "
            "and re-simulation)", ["workers", "jobs", "done", "wall s", "warm-up s",
                                   "job phase s", "jobs/s (job phase)", "ms per job"], rows,
            f"2 workers / 1 worker: {rates[2][1] / rates[1][1]:.2f}x in the job phase (first "
            f"submission to last result), "
            f"{rates[2][0] / rates[1][0]:.2f}x in wall time with the one-off warm-up "
            f"(building the shooting functions once in the parent before forking); best of "
            f"{reps} interleaved runs each; the results, written without an fsync each, are "
            f"made durable by one syncfs at the end ("
            f"{max(r[2]['timing'].get('flush_s', 0.0) for r in runs[2]) * 1e3:.0f} ms at most, "
            f"in the wall time). A job takes {slow:.2f}x as long while both cores "
            f"work (contention, the parent's dispatching included; the speed-up is bounded "
            f"by 2 / that). "
            f"Goal: >= 1.8x on 2 cores.")


def optimize_section(quick: bool):
    """One-parameter optimum (nc_hopper G2 at dx = 2, least cost of transport over alpha_0):
    IPOPT on the shooting system against CMA-ES on Newton solves and the event-based ledger."""
    import cma

    from slipgen.energetics import orbit_energetics
    from slipgen.optimize import optimize_gait

    cm = compile_model(load_model("nc_hopper"))
    fix = {"dx": 2.0}
    optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["alpha_0"], fix, floquet=False)
    rows = []
    lm = None
    for hessian in (["limited-memory"] if quick else ["limited-memory", "exact"]):
        res = {}

        def run():
            res["r"] = optimize_gait(cm, "G2", "cost_of_transport", "minimize", ["alpha_0"],
                                     fix, hessian=hessian, floquet=False)[0]["optimization"]

        t = best(run, 3 if hessian == "limited-memory" and not quick else 1)
        o = res["r"]
        lm = lm or o
        rows.append([f"IPOPT, {hessian} Hessian", f"{t:.3f}", o["iterations"],
                     o["stride_evaluations"], f"{o['value']:.12f}",
                     f"{o['free']['alpha_0']:.9f}", f"{o['kkt_residual']:.1e}",
                     f"{o['stride_evaluations'] / lm['stride_evaluations']:.2g}x"])
    if not quick:
        pattern = gait_pattern(cm.model, "G2")
        seed = solve_gait(cm, "G2", fix)
        count = {"strides": 0}

        def cot(a):
            o = solve_gait(cm, "G2", fix, {"alpha_0": float(a[0])}, seed)
            count["strides"] += len(o.stats["residual_history"]) + \
                o.stats["jacobian_evaluations"]
            return orbit_energetics(cm, pattern, o)["cost_of_transport"]

        t0 = time.perf_counter()
        es = cma.CMAEvolutionStrategy([0.02], 0.01, {"verbose": -9, "seed": 3, "tolfun": 1e-13,
                                                     "tolx": 1e-8, "maxfevals": 400})
        es.optimize(cot)
        t = time.perf_counter() - t0
        rows.append(["CMA-ES (pycma), Newton solve + event-based ledger per evaluation",
                     f"{t:.3f}", es.result.iterations, count["strides"],
                     f"{es.result.fbest:.12f}", f"{es.result.xbest[0]:.9f}", "-",
                     f"{count['strides'] / lm['stride_evaluations']:.0f}x"])
    return ("One-parameter optimum (nc_hopper G2 at dx = 2: least cost of transport over "
            "alpha_0)", ["method", "time s", "iterations", "stride-map evaluations",
                         "cost of transport", "alpha_0", "KKT residual",
                         "stride evaluations / IPOPT's"], rows,
            "IPOPT: slipgen optimize's program (starting solve, re-mesh check, re-solve as an "
            "orbit, no Floquet), best of 3; stride-map evaluations are the program's "
            "constraint, Jacobian, objective and gradient evaluations. CMA-ES: sigma 0.01 from "
            "alpha_0 = 0.02, each evaluation a Newton solve from a neighbour (its residual and "
            "Jacobian evaluations counted) and the event-based ledger. Goal: under 0.5 s, and "
            ">= 10x fewer stride-map evaluations than CMA-ES.")


def discovery_section(quick: bool):
    """Full-state against reduced monodromy of a tied gait, and the whole gait atlas."""
    from slipgen.atlas import build_atlas
    from slipgen.floquet import floquet
    from slipgen.jobs import ATLAS

    cm = compile_model(load_model("extended_slip_biped"))
    solver = orbit_solver(cm, "HP")
    o = solve_gait(cm, "HP", {"y": 1.3})
    floquet(solver, o)                                   # build the untied functions once
    t_red = best(lambda: monodromy_exact(solver, o), 20)
    t_full = best(lambda: floquet(solver, o), 20)
    rows = [["full-state Floquet (untied system, blocks) vs reduced monodromy, HP y = 1.3",
             f"{t_full * 1e3:.2f} ms", f"{t_red * 1e3:.2f} ms", f"{t_full / t_red:.2f}x", "-",
             "-"]]
    if quick:
        args = dict(y_range=(1.1, 1.3), depth=1, max_points=60, branch_points=15)
        what = "atlas HP over y 1.1-1.3, depth 1, 15 points per family"
    else:
        args = dict(y_range=(ATLAS.y_min, ATLAS.y_max), depth=ATLAS.depth,
                    max_points=ATLAS.max_points, branch_points=ATLAS.branch_points)
        what = "slipgen atlas extended_slip_biped (defaults: every in-place gait)"
    failures: list = []
    workers = min(4, os.cpu_count() or 1)           # as the command line's default
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    entries = build_atlas(cm, None if not quick else "HP", failures=failures, workers=workers,
                          **args)
    dt = time.perf_counter() - t0
    load = f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f}"
    pts = sum(len(e.branch.points) for e in entries)
    rows.append([f"{what}, {workers} workers ({load})", f"{dt:.1f} s", "-", "-",
                 f"{len(entries)} families, {pts} points", f"{len(failures)} not followed"])
    return ("Discovery (extended_slip_biped)",
            ["what", "time", "reduced", "ratio", "found", "failures"], rows,
            "Goals: full-state monodromy at most 2x the reduced one; the default atlas within "
            "10 minutes on 2 cores. Families not followed are listed with their reason in the "
            "atlas's summary.")


SECTIONS = ["startup", "codegen", "optlevel", "rhs", "stride", "solve", "monodromy",
            "continuation", "continuation_cost", "pantograph", "scaling", "batch", "optimize",
            "discovery"]


def run_all(quick: bool, figures: Path, only: list[str] | None = None):
    """The sections in order (`only`: those named, e.g. ["continuation_cost", "batch"])."""
    out = []
    for name in SECTIONS:
        if only and name not in only:
            continue
        fn = globals()[f"{name}_section"]
        out.append(fn(quick, figures) if name == "monodromy" else fn(quick))
    return out
