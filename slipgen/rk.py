"""Explicit Runge-Kutta steps: Butcher tableaux and one step as a CasADi expression.

    x+ = x + h sum_i b_i k_i,   k_i = f(x + h sum_j a_ij k_j)

rk4 is the classical scheme; dop853 the Dormand-Prince 8th-order scheme (12 stages), with
coefficients taken from scipy's DOP853 implementation.
"""
from __future__ import annotations

from functools import lru_cache


@lru_cache(maxsize=None)
def tableau(method: str):
    if method == "rk4":
        return ([[], [0.5], [0.0, 0.5], [0.0, 0.0, 1.0]], [1 / 6, 1 / 3, 1 / 3, 1 / 6])
    if method == "dop853":
        from scipy.integrate._ivp import dop853_coefficients as dc

        s = dc.N_STAGES
        return ([list(map(float, dc.A[i, :i])) for i in range(s)], list(map(float, dc.B)))
    raise ValueError(f"unknown integration method {method!r} (rk4 or dop853)")


@lru_cache(maxsize=None)
def dop853_error_weights():
    """(E3, E5): the weights on the 12 stages and f(x+) of DOP853's embedded 3rd- and
    5th-order error estimates (Hairer, Norsett & Wanner, Solving ODEs I, II.10)."""
    from scipy.integrate._ivp import dop853_coefficients as dc

    return list(map(float, dc.E3)), list(map(float, dc.E5))


def stages(f, x, h, method: str, f0=None):
    """(x+, [k_1..k_s]) of one step of x' = f(x); f0 = f(x) when already known (FSAL)."""
    A, B = tableau(method)
    ks = [f(x) if f0 is None else f0]
    for i in range(1, len(B)):
        xi = x
        for j, a in enumerate(A[i]):
            if a != 0:
                xi = xi + (h * a) * ks[j]
        ks.append(f(xi))
    out = x
    for b, k in zip(B, ks):
        if b != 0:
            out = out + (h * b) * k
    return out, ks


def step(f, x, h, method: str):
    """One step of x' = f(x) with step h; f maps a state expression to its derivative."""
    return stages(f, x, h, method)[0]
