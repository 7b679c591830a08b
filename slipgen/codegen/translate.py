"""sympy -> CasADi SX: expression trees translated node by node, common subtrees shared."""
from __future__ import annotations

import casadi as ca
import numpy as np
import sympy as sp

from ..errors import CodegenError

_UNARY = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan, sp.sinh: ca.sinh, sp.cosh: ca.cosh,
    sp.tanh: ca.tanh, sp.Abs: ca.fabs, sp.sign: ca.sign,
}


def to_casadi(expr: sp.Expr, table: dict, cache: dict | None = None):
    """Translate a sympy expression tree into CasADi, sharing common subtrees."""
    cache = {} if cache is None else cache

    def tr(e):
        if e in cache:
            return cache[e]
        if e in table:
            r = table[e]
        elif e.is_Number:
            r = float(e)
        elif e is sp.pi:
            r = float(np.pi)
        elif e.is_Add:
            args = [tr(a) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = r + a
        elif e.is_Mul:
            args = [tr(a) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = r * a
        elif e.is_Pow:
            base, ex = e.args
            b = tr(base)
            if ex == sp.Rational(1, 2):
                r = ca.sqrt(b)
            elif ex == -1:
                r = 1 / b
            elif ex.is_Integer and abs(int(ex)) <= 4:
                n = int(ex)
                r = b
                for _ in range(abs(n) - 1):
                    r = r * b
                if n < 0:
                    r = 1 / r
            else:
                r = b ** tr(ex)
        elif e.func in _UNARY:
            r = _UNARY[e.func](tr(e.args[0]))
        elif e.func == sp.atan2:
            r = ca.atan2(tr(e.args[0]), tr(e.args[1]))
        elif isinstance(e, sp.Piecewise):
            r = None
            for val, cond in reversed(e.args):
                v = tr(val)
                r = v if (cond is sp.true or r is None) else ca.if_else(tr_cond(cond), v, r)
        elif e.func in (sp.Max, sp.Min):
            f = ca.fmax if e.func == sp.Max else ca.fmin
            args = [tr(a) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = f(r, a)
        else:
            raise CodegenError(f"cannot translate sympy {e.func.__name__} to CasADi")
        cache[e] = r
        return r

    def tr_cond(c):
        if isinstance(c, sp.core.relational.Relational):
            a, b = tr(c.lhs), tr(c.rhs)
            return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b,
                    "==": a == b, "!=": a != b}[c.rel_op]
        if isinstance(c, sp.And):
            r = tr_cond(c.args[0])
            for a in c.args[1:]:
                r = ca.logic_and(r, tr_cond(a))
            return r
        if isinstance(c, sp.Or):
            r = tr_cond(c.args[0])
            for a in c.args[1:]:
                r = ca.logic_or(r, tr_cond(a))
            return r
        raise CodegenError(f"cannot translate condition {c}")

    return tr(sp.sympify(expr))


def matrix_to_casadi(m: sp.Matrix, table: dict, cache: dict) -> ca.SX:
    out = ca.SX(m.shape[0], m.shape[1])
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if m[i, j] != 0:
                out[i, j] = to_casadi(m[i, j], table, cache)
    return out
