"""Compiled functions against symbolic ones, their Jacobians, contact physics and the cache."""
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from slipgen.codegen import CompiledModel, build_key
from slipgen.model import load_model

from conftest import MODEL_NAMES, random_state


def _inputs(cm, rng, f):
    """Random inputs for a function by its input names: x, p, s (thrust) or m (liftoff mask)."""
    m = cm.model
    p = cm.params()
    L = len(m.legs)
    by_name = {"x": random_state(m, rng, p), "p": p,
               "s": rng.integers(0, 2, L).astype(float),
               "m": rng.integers(0, 2, L).astype(float)}
    return [by_name[f.name_in(i)] for i in range(f.n_in())]


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_compiled_equals_symbolic(name, compiled):
    cm = compiled(name)
    sym = cm.symbolic.functions
    rng = np.random.default_rng(7)
    assert set(sym) == set(cm.functions)
    for fname in cm.functions:
        for _ in range(5):
            args = _inputs(cm, rng, cm.functions[fname])
            a = np.array(cm.functions[fname](*args), float)
            b = np.array(sym[fname](*args), float)
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12), fname


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_compiled_jacobian_matches_finite_differences(name, compiled):
    cm = compiled(name)
    rng = np.random.default_rng(11)
    L = len(cm.model.legs)
    mode = "1" + "0" * (L - 1)
    for fname in (f"dynamics_{mode}", f"contact_force_{mode}", f"impact_{mode}",
                  f"dynamics_{'0' * L}", "legs", "energy"):
        f = cm.functions[fname]
        args = _inputs(cm, rng, f)
        X = ca.MX.sym("x", cm.model.nx)
        if fname.startswith("dynamics_"):          # compiled without a derivative: dfdx
            J = np.array(cm.functions["dfdx_" + fname.split("_")[1]](*args), float)
        else:
            Jf = ca.Function("J", [X], [ca.jacobian(f(X, *args[1:]), X)])
            J = np.array(Jf(args[0]), float)
        # fourth-order central differences at several steps: compare at the error floor of
        # the V-shaped curve (truncation on the right, round-off on the left)
        errs = []
        for h in (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5):
            def d(k):
                return np.column_stack([np.array(f(args[0] + k * h * e, *args[1:]), float)
                                        .ravel() for e in np.eye(cm.model.nx)])
            Jfd = (8 * (d(1) - d(-1)) - (d(2) - d(-2))) / (12 * h)
            errs.append(np.abs(J - Jfd).max() / (1 + np.abs(J).max()))
        assert min(errs) < 1e-7, (fname, errs)


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.filterwarnings("ignore:invalid value encountered in arccos")
def test_accelerations_satisfy_the_equations_of_motion(name, compiled):
    """Compiled qdd and lambda of every contact set against the sympy terms, lambdified:
    M qdd - sum_c J_c^T lambda_c = -(b + dU_e/dq + d) and J_c qdd = -Jdot_c qd (whichever
    factorisation the generator uses; massless legs' rows in flight hold a flight law).
    (The pantograph's lambdified Piecewise evaluates its unused arccos branch too.)"""
    import itertools

    import sympy as sp

    from slipgen.mechanics import Mechanics

    cm = compiled(name)
    m = cm.model
    me = Mechanics(m)
    n, L = m.nq, len(m.legs)
    args = [list(me.q), list(me.qd), me.p, me.thrust]
    M = sp.lambdify(args, me.M, "numpy")
    f = sp.lambdify(args, -(me.b + me.dUe + me.damping), "numpy")
    Js = [sp.lambdify(args, t.J, "numpy") for t in me.legs]
    Jd = [sp.lambdify(args, t.Jdqd, "numpy") for t in me.legs]
    rng = np.random.default_rng(3)
    p = cm.params()
    for c in itertools.product((0.0, 1.0), repeat=L):
        flight_rows = [i for k, t in enumerate(me.legs) if t.flight_coords and not c[k]
                       for i in t.flight_coords]
        rows = [i for i in range(n) if i not in flight_rows]
        for _ in range(4):
            x = random_state(m, rng, p)
            s = rng.integers(0, 2, L).astype(float)
            a = (x[:n], x[n:], p, s)
            qdd = np.array(cm.mode("dynamics", c)(x, p, s), float).ravel()[n:]
            lam = np.array(cm.mode("contact_force", c)(x, p, s), float).ravel()
            force = sum(np.asarray(Js[i](*a), float).T @ lam[2 * i:2 * i + 2] for i in range(L))
            lhs = np.asarray(M(*a), float) @ qdd - force
            rhs = np.asarray(f(*a), float).ravel()
            scale = 1 + np.abs(rhs).max() + np.abs(force).max()
            assert np.abs(lhs - rhs)[rows].max() < 1e-10 * scale, (name, c)
            for i in range(L):
                if c[i]:
                    acc = np.asarray(Js[i](*a), float) @ qdd + np.asarray(Jd[i](*a), float).ravel()
                    assert np.abs(acc).max() < 1e-10 * (1 + np.abs(qdd).max()), (name, c)
                else:
                    assert np.all(lam[2 * i:2 * i + 2] == 0.0), (name, c)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_pinned_feet_do_not_accelerate(name, compiled):
    cm = compiled(name)
    m = cm.model
    rng = np.random.default_rng(5)
    p = cm.params()
    L = len(m.legs)
    X = ca.MX.sym("x", m.nx)
    legvel = ca.Function("v", [X], [cm.functions["legs"](X, p)])
    for _ in range(5):
        c = np.ones(L)
        x = random_state(m, rng, p)
        x = np.array(cm.mode("impact", c)(x, p), float).ravel()  # consistent: feet at rest
        xd = np.array(cm.mode("dynamics", c)(x, p, rng.integers(0, 2, L).astype(float)),
                      float).ravel()
        # foot acceleration = d/dt (foot velocity) along the flow
        jac = np.array(ca.Function("J", [X], [ca.jacobian(legvel(X), X)])(x), float)
        acc = jac @ xd
        for i in range(L):
            assert abs(acc[7 * i + 2]) < 1e-9 and abs(acc[7 * i + 3]) < 1e-9


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_impact_map_removes_foot_velocity_and_never_adds_energy(name, compiled):
    cm = compiled(name)
    m = cm.model
    rng = np.random.default_rng(9)
    p = cm.params()
    L = len(m.legs)
    for _ in range(10):
        x = random_state(m, rng, p)
        c = np.zeros(L)
        c[rng.integers(0, L)] = 1
        xp = np.array(cm.mode("impact", c)(x, p), float).ravel()
        legs = cm.call("legs", xp, p)
        for i in range(L):
            if c[i]:
                assert np.allclose(legs[7 * i + 2: 7 * i + 4], 0, atol=1e-12)
        assert np.allclose(xp[:m.nq], x[:m.nq])
        T0 = cm.call("energy", x, p, np.zeros(L))[0]
        T1 = cm.call("energy", xp, p, np.zeros(L))[0]
        assert T1 <= T0 + 1e-12


def _copy_model(directory, text_change=""):
    directory.mkdir(parents=True, exist_ok=True)
    src = Path(load_model("slip").source_path).read_text() + text_change
    f = directory / "myslip.py"
    f.write_text(src.replace('Template("slip"', 'Template("myslip"'))
    return f


def test_cache_key_follows_the_compiled_declarations_and_options(tmp_path):
    """The library's key changes with what is compiled (a declaration, the options), not with
    comments, texts or gaits and seeds."""
    m1 = load_model(str(_copy_model(tmp_path / "a")))
    m2 = load_model(str(_copy_model(tmp_path / "b", "\n# a comment compiles to nothing\n")))
    m3 = load_model(str(_copy_model(tmp_path / "c", '\nmodel.gait("run2", "hop", seed={"apex": '
                                                    '{"y": 1.0}})\n')))
    m4 = load_model(str(_copy_model(tmp_path / "d", '\nmodel.damper("d", m, l)\n')))
    assert build_key(m1, {}) == build_key(m2, {}) == build_key(m3, {})
    assert build_key(m1, {}) != build_key(m4, {})
    assert build_key(m1, {"cflags": ["-O1"]}) != build_key(m1, {"cflags": ["-O2"]})
    assert build_key(m1, {}) == build_key(load_model(str(tmp_path / "a" / "myslip.py")), {})


def test_corrupt_library_is_rebuilt(tmp_path):
    m = load_model(str(_copy_model(tmp_path)))
    cm = CompiledModel(m, directory=tmp_path / "cache")
    assert cm.built
    data = cm.library.read_bytes()
    broken = cm.library.with_suffix(".tmp")
    broken.write_bytes(data[: len(data) // 3])           # a truncated library, as after a crash
    os.replace(broken, cm.library)
    cm2 = CompiledModel(m, directory=tmp_path / "cache")
    assert cm2.built                                       # rebuilt, not loaded
    cm3 = CompiledModel(m, directory=tmp_path / "cache")
    assert not cm3.built                                   # now a cache hit
    x = np.array([0, 1.0, 0.3, 1.0, 5, 0, 0, 0.0])
    assert np.allclose(cm3.call("legs", x, cm3.params())[1], 1.0 - np.cos(0.3))


def test_two_processes_building_at_once(tmp_path):
    f = _copy_model(tmp_path)
    code = ("import sys; from slipgen.model import load_model; from slipgen.codegen import "
            "CompiledModel; cm = CompiledModel(load_model(sys.argv[1]), directory=sys.argv[2]);"
            " print(cm.call('energy', [0,1,0,1,1,0,0,0], cm.params(), [0])[0])")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(f), str(tmp_path / "c")],
                              stdout=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert all(abs(float(o) - 40.0) < 1e-9 for o in outs)   # m/2 dx^2 = 40 J
    libs = list((tmp_path / "c").glob("*.so"))
    assert len(libs) == 1
    man = json.loads(next((tmp_path / "c").glob("*.json")).read_text())
    import hashlib
    assert man["sha256"] == hashlib.sha256(libs[0].read_bytes()).hexdigest()
    assert not [p for p in (tmp_path / "c").iterdir() if p.name.startswith(".")]


def test_generate_and_solve_build_under_one_key():
    """`slipgen generate` at the default level and compile_model (solve, simulate, ...) agree
    on the cache key; the key covers every module of the code generator."""
    import slipgen.codegen as cg
    from slipgen.codegen import DEFAULT_OPTIONS

    m = load_model("nc_hopper")
    level = next(f for f in DEFAULT_OPTIONS["cflags"] if f.startswith("-O"))
    assert build_key(m, {**DEFAULT_OPTIONS, **cg.options_at_level(level)}) == \
        build_key(m, DEFAULT_OPTIONS)
    assert build_key(m, {**DEFAULT_OPTIONS, **cg.options_at_level("-O2")}) != \
        build_key(m, DEFAULT_OPTIONS)
    modules = {p.name for p in Path(cg.__file__).parent.glob("*.py")}
    assert {"translate.py", "dynamics.py", "build.py", "__init__.py"} <= modules


@pytest.mark.parametrize("name", ["nc_biped", "extended_slip_hopper"])
def test_dfdx_is_the_jacobian_of_the_compiled_dynamics(name, compiled):
    """dfdx_<mode> (the mesh's stiffness rates) equals central differences of dynamics_<mode>;
    the dynamics are compiled without a derivative, so differentiating them through the model
    library fails instead of giving zeros."""
    cm = compiled(name)
    m = cm.model
    rng = np.random.default_rng(11)
    p = cm.params()
    L = len(m.legs)
    for c in itertools.product((0.0, 1.0), repeat=L):
        x = random_state(m, rng, p)
        s = rng.integers(0, 2, L).astype(float)
        f = lambda y: np.array(cm.mode("dynamics", c)(y, p, s), float).ravel()  # noqa: E731
        h = 1e-6
        fd = np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(m.nx)])
        J = np.array(cm.mode("dfdx", c)(x, p, s), float)
        assert np.abs(J - fd).max() < 1e-6 * (1 + np.abs(fd).max()), c
    X = ca.MX.sym("x", m.nx)
    with pytest.raises(RuntimeError):
        F = ca.Function("J", [X], [ca.jacobian(cm.mode("dynamics", c)(X, p, s), X)])
        F(x)
