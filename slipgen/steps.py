"""Compiled one-step maps of explicit Runge-Kutta schemes, with their exact Jacobians.

For the shooting formulation: per mode (contact set c, thrust flags s) and scheme, one C
library holds

    rkstep(x, [p; h])              -> x+ = x + h sum_i b_i k_i,  k_i = f(y_i),
                                      y_i = x + h sum_j a_ij k_j
    jac_rkstep(x, [p; h], x+)      -> (dx+/dx, dx+/d[p; h])

The Jacobian is the variational recursion of the same stages (exact for the discrete map):
with u = (x, p, h),

    Y_i = [I 0 0] + h sum_j a_ij K_j + (sum_j a_ij k_j) e_h^T
    K_i = f_x(y_i) Y_i + [0 f_p(y_i) 0]
    dx+/du = [I 0 0] + h sum_i b_i K_i + (sum_i b_i k_i) e_h^T

One variational stage (f(y), f_x(y) Y + [0 f_p(y) 0]) is an SX function (scalar C code that
skips the structural zeros of f_x); the stages are an MX graph calling it, so the library
stays small (seconds to compile).
Loaded with casadi.external, CasADi's AD uses jac_rkstep for every derivative of the step.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca

from . import rk
from .codegen import CompiledModel, cache_dir, mode_bits
from .flow import build_libraries


OPTIMISATION = "-O2"     # measured: Jacobians 1.4x faster than -O1 for 1.7 s more compile


def _key(cm: CompiledModel, c, s, method: str) -> str:
    h = hashlib.sha256(f"{cm.key}|{mode_bits(c)}|{list(s)}|{method}|{OPTIMISATION}".encode())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:20]


def library_path(cm: CompiledModel, c, s, method: str) -> Path:
    return cache_dir() / "steps" / f"{cm.model.name}_{method}_{_key(cm, c, s, method)}.so"


def step_functions(cm: CompiledModel, c, s, method: str) -> list[ca.Function]:
    sym = cm.symbolic
    nx, npar = cm.model.nx, len(cm.model.params)
    x, p = ca.SX.sym("x", nx), ca.SX.sym("p", npar)
    f = sym.mode("dynamics", c)(x, p, s)
    F = ca.Function("f", [x, p], [f])
    nu = nx + npar + 1
    Ysym = ca.SX.sym("Y", nx, nu)
    fx, fp = ca.jacobian(f, x), ca.jacobian(f, p)
    # one stage of the variational recursion in scalar code: (f(y), f_x Y + [0 f_p 0])
    VS = ca.Function("vstage", [x, p, Ysym],
                     [f, ca.mtimes(fx, Ysym) + ca.horzcat(ca.SX.zeros(nx, nx), fp,
                                                          ca.SX.zeros(nx, 1))])
    A, B = rk.tableau(method)

    xs, ph = ca.SX.sym("x", nx), ca.SX.sym("ph", npar + 1)
    xn = rk.step(lambda xi: F(xi, ph[:npar]), xs, ph[npar], method)
    step = ca.Function("rkstep", [xs, ph], [xn], ["x", "ph"], ["xn"])

    xm, phm = ca.MX.sym("x", nx), ca.MX.sym("ph", npar + 1)
    pm, hm = phm[:npar], phm[npar]
    I0 = ca.horzcat(ca.MX.eye(nx), ca.MX.zeros(nx, npar + 1))
    eh = ca.DM.zeros(1, nu)
    eh[0, nu - 1] = 1.0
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
        fi, Ki = VS(y, pm, Y)
        ks.append(fi)
        Ks.append(Ki)
    D, acc = I0, None
    for b, k, K in zip(B, ks, Ks):
        if b != 0:
            D = D + (hm * b) * K
            acc = b * k if acc is None else acc + b * k
    D = D + ca.mtimes(acc, eh)
    out = ca.MX.sym("out_xn", ca.Sparsity(nx, 1))
    jac = ca.Function("jac_rkstep", [xm, phm, out], [D[:, :nx], D[:, nx:]],
                      ["x", "ph", "out_xn"], ["jac_xn_x", "jac_xn_ph"])
    return [step, jac]


_LOADED: dict[Path, ca.Function] = {}


def compiled_steps(cm: CompiledModel, modes: list[tuple], method: str) -> dict[tuple, ca.Function]:
    """{(c, s): rkstep external} for the given modes, building missing libraries in parallel."""
    paths = {(tuple(c), tuple(s)): library_path(cm, c, s, method) for c, s in modes}
    build_libraries(cm, {path: (lambda c=c, s=s: step_functions(cm, list(c), list(s), method))
                         for (c, s), path in paths.items()},
                    f"the {method} steps of {cm.model.name}", level=OPTIMISATION)
    out = {}
    for mode, path in paths.items():
        if path not in _LOADED:
            _LOADED[path] = ca.external("rkstep", str(path))
        out[mode] = _LOADED[path]
    return out
