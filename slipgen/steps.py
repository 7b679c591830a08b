"""Compiled one-step maps of explicit Runge-Kutta schemes, with their exact Jacobians.

For the shooting formulation: per mode (contact set c, thrust flags s), scheme and set F of
free parameters (controls, a continuation parameter), one C library holds

    rkstep(x, u, r)            -> x+ = x + h sum_i b_i k_i,  k_i = f(y_i, p),
                                  y_i = x + h sum_j a_ij k_j,
                                  u = (h, p_F) and r = the other parameters
    jac_rkstep(x, u, r, x+)    -> (dx+/dx, dx+/du, 0)

and, where the graph needs the dynamics themselves differentiated (an apex in stance must be a
maximum of the height: -ddy > 0), a library of xdot(x, p_F, r) with its Jacobian.

r is declared non-differentiable (is_diff_in): the graph never differentiates with respect to
fixed parameters, so their columns are never formed. The Jacobian is the variational recursion
of the same stages (exact for the discrete map): with v = (x, h, p_F),

    Y_i = [I 0 0] + h sum_j a_ij K_j + (sum_j a_ij k_j) e_h^T
    K_i = f_x(y_i) Y_i + [0 0 f_pF(y_i)]
    dx+/dv = [I 0 0] + h sum_i b_i K_i + (sum_i b_i k_i) e_h^T

One variational stage (f(y), f_x(y) Y + [0 0 f_pF(y)]) is an SX function (scalar C code that
skips the structural zeros of f_x); the stages are an MX graph calling it, so the library
stays small (seconds to compile; fully inlined SX was measured no faster and 15x slower to
build).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca
import numpy as np

from . import rk
from .codegen import CompiledModel, build_libraries, cache_dir, mode_bits, source_hash

OPTIMISATION = "-O2"     # measured: Jacobians 1.4x faster than -O1 for 1.7 s more compile
NEWTON_MIN, NEWTON_MAX = 1, 12   # full Newton iterations on an implicit scheme's stages
NEWTON_TOL = 1e-10       # the last correction relative to 1 + |K|: converged below it


def _key(cm: CompiledModel, c, s, method: str, free: tuple[int, ...]) -> str:
    h = hashlib.sha256(f"{cm.key}|{mode_bits(c)}|{list(s)}|{method}|{list(free)}|"
                       f"{OPTIMISATION}".encode())
    h.update(source_hash(__file__).encode())
    h.update(source_hash(rk.__file__).encode())
    return h.hexdigest()[:20]


def library_path(cm: CompiledModel, c, s, method: str, free: tuple[int, ...]) -> Path:
    return cache_dir() / "steps" / f"{cm.model.name}_{method}_{_key(cm, c, s, method, free)}.so"


_LOADED: dict[Path, ca.Function] = {}


def split_params(n_params: int, free: tuple[int, ...]) -> list[int]:
    """Indices of the fixed parameters r, in order."""
    return [i for i in range(n_params) if i not in free]


def _mode_rhs(cm: CompiledModel, c, s, free: tuple[int, ...]):
    """(x, pF, r, f(x, p)) in SX: the mode's dynamics with p split into free and fixed."""
    nx, npar = cm.model.nx, len(cm.model.params)
    fixed = split_params(npar, free)
    x, pF, r = ca.SX.sym("x", nx), ca.SX.sym("pF", len(free)), ca.SX.sym("r", len(fixed))
    parts = [None] * npar
    for k, i in enumerate(free):
        parts[i] = pF[k]
    for k, i in enumerate(fixed):
        parts[i] = r[k]
    return x, pF, r, cm.symbolic.mode("dynamics", c)(x, ca.vertcat(*parts), s)


def xdot_functions(cm: CompiledModel, c, s, free: tuple[int, ...] = ()) -> list[ca.Function]:
    """xdot(x, pF, r) = f(x, p) of one mode and jac_xdot (columns in x and pF; r is not
    differentiated): the model library's dynamics carry no derivative."""
    x, pF, r, f = _mode_rhs(cm, c, s, free)
    out = ca.SX.sym("out_xdot", ca.Sparsity(x.numel(), 1))
    return [ca.Function("xdot", [x, pF, r], [f], ["x", "pF", "r"], ["xdot"]),
            ca.Function("jac_xdot", [x, pF, r, out],
                        [ca.jacobian(f, x), ca.jacobian(f, pF),
                         ca.SX(ca.Sparsity(x.numel(), r.numel()))],
                        ["x", "pF", "r", "out_xdot"],
                        ["jac_xdot_x", "jac_xdot_pF", "jac_xdot_r"])]


def compiled_xdot(cm: CompiledModel, c, s, free: tuple[int, ...] = ()) -> ca.Function:
    """The xdot external of one mode (xdot_functions), built on first use."""
    free = tuple(free)
    path = library_path(cm, c, s, "xdot", free)
    build_libraries(cm, {path: lambda: xdot_functions(cm, list(c), list(s), free)},
                    f"the differentiable dynamics of {cm.model.name}", level=OPTIMISATION)
    if path not in _LOADED:
        _LOADED[path] = ca.external("xdot", str(path), {"is_diff_in": [True, True, False]})
    return _LOADED[path]


def step_functions(cm: CompiledModel, c, s, method: str,
                   free: tuple[int, ...] = ()) -> list[ca.Function]:
    """[rkstep, jac_rkstep] of one mode and scheme (the module docstring); an implicit
    scheme's rkstep has a second output, its stages."""
    if rk.is_implicit(method):
        return _implicit_step_functions(cm, c, s, method, free)
    nx = cm.model.nx
    nf, nr = len(free), len(cm.model.params) - len(free)
    x, pF, r, f = _mode_rhs(cm, c, s, free)
    F = ca.Function("f", [x, pF, r], [f])
    nv = nx + 1 + nf
    Ysym = ca.SX.sym("Y", nx, nv)
    # one stage of the variational recursion in scalar code: (f(y), f_x Y + [0 0 f_pF])
    VS = ca.Function("vstage", [x, pF, r, Ysym],
                     [f, ca.mtimes(ca.jacobian(f, x), Ysym)
                      + ca.horzcat(ca.SX.zeros(nx, nx + 1), ca.jacobian(f, pF))])
    A, B = rk.tableau(method)

    xs, us, rs = ca.SX.sym("x", nx), ca.SX.sym("u", 1 + nf), ca.SX.sym("r", nr)
    xn = rk.step(lambda xi: F(xi, us[1:], rs), xs, us[0], method)
    step = ca.Function("rkstep", [xs, us, rs], [xn], ["x", "u", "r"], ["xn"])

    xm, um, rm = ca.MX.sym("x", nx), ca.MX.sym("u", 1 + nf), ca.MX.sym("r", nr)
    hm, pFm = um[0], um[1:]
    I0 = ca.horzcat(ca.MX.eye(nx), ca.MX.zeros(nx, 1 + nf))
    eh = ca.DM.zeros(1, nv)
    eh[0, nx] = 1.0
    ks, Ks = [], []
    for i in range(len(B)):
        y, Y, acc = xm, I0, None
        for j, a in enumerate(A[i]):
            if a != 0:
                y = y + (hm * a) * ks[j]
                Y = Y + (hm * a) * Ks[j]
                acc = a * ks[j] if acc is None else acc + a * ks[j]
        if acc is not None:
            Y = Y + ca.mtimes(acc, eh)
        fi, Ki = VS(y, pFm, rm, Y)
        ks.append(fi)
        Ks.append(Ki)
    D, acc = I0, None
    for b, k, K in zip(B, ks, Ks):
        if b != 0:
            D = D + (hm * b) * K
            acc = b * k if acc is None else acc + b * k
    D = D + ca.mtimes(acc, eh)
    out = ca.MX.sym("out_xn", ca.Sparsity(nx, 1))
    jac = ca.Function("jac_rkstep", [xm, um, rm, out],
                      [D[:, :nx], D[:, nx:], ca.MX(ca.Sparsity(nx, nr))],
                      ["x", "u", "r", "out_xn"], ["jac_xn_x", "jac_xn_u", "jac_xn_r"])
    return [step, jac]


def stage_matrix(A, h, jacobians):
    """M = I - h [a_ij f_x(y_i)]: the stage equations' Jacobian dG/dK."""
    ns, n = len(A), jacobians[0].shape[0]
    return ca.MX.eye(ns * n) - h * ca.blockcat([[A[i][j] * jacobians[i] for j in range(ns)]
                                                for i in range(ns)])


def second_order(x, f, n: int) -> bool:
    """Is x' = f(x) in second-order form, x = (q, u) with q' = u exactly (symbolically)?"""
    return x.shape[0] == 2 * n and all(ca.is_equal(f[i], x[n + i], 1) for i in range(n))


def _newton_iteration(FJ, A, nx: int, params: list, n: int | None):
    """(K, e, x, h, *params) -> (K - d, |d|_inf): one Newton iteration on the stage
    equations G(K) = 0, d = (dG/dK)^-1 G. For a system in second-order form (n: solve_stages)
    by block elimination: with G = (G_P, G_V) per stage,

        reduced_matrix d_V = G_V + h a_q,i (A G_P)_i,   d_P = G_P + h (A d_V)_i

    (a 3n system instead of 3 * 2n; the same iterate)."""
    ns = len(A)
    Ks, es, xs, hs = ca.MX.sym("K", ns * nx), ca.MX.sym("e"), ca.MX.sym("x", nx), ca.MX.sym("h")
    ps = [ca.MX.sym(f"p{i}", q.sparsity()) for i, q in enumerate(params)]
    Kl = [Ks[i * nx:(i + 1) * nx] for i in range(ns)]
    ev = [FJ(xs + hs * sum(A[i][j] * Kl[j] for j in range(ns)), *ps) for i in range(ns)]
    G = [Kl[i] - ev[i][0] for i in range(ns)]
    if n is None:
        d = ca.solve(stage_matrix(A, hs, [e[1] for e in ev]), ca.vertcat(*G), "qr")
    else:
        AGP = [sum(A[i][j] * G[j][:n] for j in range(ns)) for i in range(ns)]
        dV = ca.solve(reduced_matrix(A, hs, [e[1] for e in ev], n),
                      ca.vertcat(*[G[i][n:] + hs * ca.mtimes(ev[i][1][n:, :n], AGP[i])
                                   for i in range(ns)]), "qr")
        dVl = [dV[i * n:(i + 1) * n] for i in range(ns)]
        d = ca.vertcat(*[ca.vertcat(G[i][:n] + hs * sum(A[i][j] * dVl[j] for j in range(ns)),
                                    dVl[i]) for i in range(ns)])
    ins = [Ks, es, xs, hs] + ps
    return ca.Function("newton_iteration", ins, [Ks - d, ca.norm_inf(d)])


def solve_stages(FJ, x, h, params: list, method: str, n: int | None = None):
    """(K, K stacked) of one implicit step from x (MX): Newton on G(K) = K_i - f(y_i) from
    K_i = f(x), FJ(y, *params) -> (f(y), f_x(y), ...); NaN where it has not converged (the
    module docstring). x, h and params are MX expressions.

    With n, a system in second-order form (second_order: x = (q, u), f = (u, a(q, u))), the
    stages K_i = (P_i, V_i) and the position equations P_i = u + h (A V)_i are linear: each
    Newton correction is solved for the velocity stages alone and the position ones follow
    (_newton_iteration), of dimension s n instead of s 2n."""
    A, B = rk.tableau(method)
    ns, nx = len(B), x.shape[0]
    it = _newton_iteration(FJ, A, nx, params, n)
    # the later iterations only while e is above the tolerance (a short-circuit switch: a
    # converged step skips the work)
    maybe = ca.Function.if_else("newton_if_needed", it,
                                ca.Function("converged", it.mx_in(), it.mx_in()[:2]))
    Kall, e = ca.repmat(FJ(x, *params)[0], ns, 1), ca.MX(np.inf)
    for k in range(NEWTON_MAX):
        args = [Kall, e, x, h] + list(params)
        if k < NEWTON_MIN:
            Kall, e = it(*args)
        else:
            Kall, e = maybe(e > NEWTON_TOL * (1 + ca.norm_inf(Kall)), *args)
    ok = e <= NEWTON_TOL * (1 + ca.norm_inf(Kall))
    Kall = ca.if_else(ok, Kall, ca.DM.nan(ns * nx, 1))
    return [Kall[i * nx:(i + 1) * nx] for i in range(ns)], Kall


def reduced_matrix(A, h, jacobians, n: int):
    """dG/dV of the velocity stage equations (solve_stages with n): I - [h^2 (A^2)_ij a_q(y_i)
    + h a_ij a_u(y_i)], a_q and a_u the lower blocks of f_x(y_i)."""
    ns = len(A)
    A2 = np.asarray(A) @ np.asarray(A)
    blocks = [[A2[i][j] * h * h * jacobians[i][n:, :n] + A[i][j] * h * jacobians[i][n:, n:]
               for j in range(ns)] for i in range(ns)]
    return ca.MX.eye(ns * n) - ca.blockcat(blocks)


def implicit_step(FJ, x, h, params: list, method: str, n: int | None = None):
    """(x+, K stacked): one step of an implicit scheme (solve_stages) in MX."""
    _, B = rk.tableau(method)
    K, Kall = solve_stages(FJ, x, h, params, method, n)
    return x + h * sum(b * k for b, k in zip(B, K)), Kall


def _implicit_step_functions(cm: CompiledModel, c, s, method: str,
                              free: tuple[int, ...]) -> list[ca.Function]:
    nx = cm.model.nx
    nf, nr = len(free), len(cm.model.params) - len(free)
    x, pF, r, f = _mode_rhs(cm, c, s, free)
    # f and its derivatives at one stage point, in scalar code (structural zeros skipped)
    FJ = ca.Function("fjac", [x, pF, r], [f, ca.jacobian(f, x), ca.jacobian(f, pF)])
    A, B = rk.tableau(method)
    ns = len(B)
    xm, um, rm = ca.MX.sym("x", nx), ca.MX.sym("u", 1 + nf), ca.MX.sym("r", nr)
    hm, pFm = um[0], um[1:]
    n = cm.model.nq if second_order(x, f, cm.model.nq) else None
    xn, Kall = implicit_step(FJ, xm, hm, [pFm, rm], method, n)
    step = ca.Function("rkstep", [xm, um, rm], [xn, Kall], ["x", "u", "r"], ["xn", "K"])

    # the Jacobian at the stages the step returned (out_K): no second Newton solve
    outx, outK = ca.MX.sym("out_xn", ca.Sparsity(nx, 1)), ca.MX.sym("out_K", ns * nx)
    K = [outK[i * nx:(i + 1) * nx] for i in range(ns)]
    ev = [FJ(xm + hm * sum(A[i][j] * K[j] for j in range(ns)), pFm, rm) for i in range(ns)]
    if n is None:
        M = stage_matrix(A, hm, [e[1] for e in ev])
        rhs = []
        for i in range(ns):
            aK = sum(A[i][j] * K[j] for j in range(ns))
            rhs.append(ca.horzcat(ev[i][1], ca.mtimes(ev[i][1], aK), ev[i][2]))
        dKdv = ca.solve(M, ca.vertcat(*rhs), "qr")
    else:
        dKdv = _reduced_stage_jacobian(A, hm, xm, K, ev, n, nf)
    eh = ca.DM.zeros(1, nx + 1 + nf)
    eh[0, nx] = 1.0
    bK = sum(B[i] * K[i] for i in range(ns))
    D = ca.horzcat(ca.MX.eye(nx), ca.MX.zeros(nx, 1 + nf)) \
        + hm * sum(B[i] * dKdv[i * nx:(i + 1) * nx, :] for i in range(ns)) + ca.mtimes(bK, eh)
    jac = ca.Function("jac_rkstep", [xm, um, rm, outx, outK],
                      [D[:, :nx], D[:, nx:], ca.MX(ca.Sparsity(nx, nr)),
                       dKdv[:, :nx], dKdv[:, nx:], ca.MX(ca.Sparsity(ns * nx, nr))],
                      ["x", "u", "r", "out_xn", "out_K"],
                      ["jac_xn_x", "jac_xn_u", "jac_xn_r", "jac_K_x", "jac_K_u", "jac_K_r"])
    return [step, jac]


def _reduced_stage_jacobian(A, h, x, K, ev, n: int, nf: int):
    """dK/dv, v = (x, h, p_F), of the stages K_i = (P_i, V_i) of a second-order system
    (solve_stages with n) by the implicit function theorem on the velocity stage equations
    V_i = a(q_i, u_i), q_i = q + h c_i u + h^2 (A^2 V)_i, u_i = u + h (A V)_i:

        reduced_matrix dV = [a_q,i | h c_i a_q,i + a_u,i | a_q,i (c_i u + 2 h (A^2 V)_i)
                             + a_u,i (A V)_i | a_p,i]
        dP_i = [0 | I | (A V)_i | 0] + h (A dV)_i

    (a_q, a_u, a_p the lower blocks of f_x(y_i) and f_pF(y_i), ev[i] = FJ(y_i))."""
    ns = len(A)
    A2 = np.asarray(A) @ np.asarray(A)
    c = [sum(A[i]) for i in range(ns)]
    u = x[n:]
    V = [K[i][n:] for i in range(ns)]
    AV = [sum(A[i][j] * V[j] for j in range(ns)) for i in range(ns)]
    rhs = []
    for i in range(ns):
        Jq, Ju, Jp = ev[i][1][n:, :n], ev[i][1][n:, n:], ev[i][2][n:, :]
        A2V = sum(A2[i][j] * V[j] for j in range(ns))
        rhs.append(ca.horzcat(Jq, h * c[i] * Jq + Ju,
                              ca.mtimes(Jq, c[i] * u + 2 * h * A2V) + ca.mtimes(Ju, AV[i]), Jp))
    dV = ca.solve(reduced_matrix(A, h, [e[1] for e in ev], n), ca.vertcat(*rhs), "qr")
    dVl = [dV[i * n:(i + 1) * n, :] for i in range(ns)]
    out = []
    for i in range(ns):
        dP = ca.horzcat(ca.MX.zeros(n, n), ca.MX.eye(n), AV[i], ca.MX.zeros(n, nf)) \
            + h * sum(A[i][j] * dVl[j] for j in range(ns))
        out += [dP, dVl[i]]
    return ca.vertcat(*out)


def compiled_steps(cm: CompiledModel, modes: list[tuple], method: str,
                   free: tuple[int, ...] = ()) -> dict[tuple, ca.Function]:
    """{(c, s): rkstep external} for the given modes, building missing libraries in parallel."""
    free = tuple(free)
    paths = {(tuple(c), tuple(s)): library_path(cm, c, s, method, free) for c, s in modes}
    build_libraries(cm, {path: (lambda c=c, s=s: step_functions(cm, list(c), list(s), method,
                                                                free))
                         for (c, s), path in paths.items()},
                    f"the {method} steps of {cm.model.name}", level=OPTIMISATION)
    out = {}
    for mode, path in paths.items():
        if path not in _LOADED:
            _LOADED[path] = ca.external("rkstep", str(path),
                                        {"is_diff_in": [True, True, False]})
        out[mode] = _LOADED[path]
    return out
