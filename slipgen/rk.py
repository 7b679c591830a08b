"""Runge-Kutta schemes: Butcher tableaux and one explicit step as a CasADi expression.

    x+ = x + h sum_i b_i k_i,   k_i = f(x + h sum_j a_ij k_j)

rk4 is the classical scheme; dop853 the Dormand-Prince 8th-order scheme (12 stages) with its
embedded 5th- and 3rd-order error estimates (Hairer, Norsett & Wanner, Solving ODEs I, II.10;
the published coefficients to double precision). radau5 is the implicit Radau IIA scheme of
order 5 (3 stages, A full, b = the last row of A: stiffly accurate, L-stable; Hairer & Wanner,
Solving ODEs II, IV.5, Table 5.6), whose stage equations steps.py solves by Newton.
"""
from __future__ import annotations

import math
from functools import lru_cache

_DOP853_A = [
    [],
    [0.05260015195876773],
    [0.0197250569845379, 0.0591751709536137],
    [0.02958758547680685, 0.0, 0.08876275643042054],
    [0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792],
    [0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242],
    [0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125],
    [0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328, -0.015319437748624402, 0.008273789163814023],
    [0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726, 27.59209969944671, 20.154067550477894, -43.48988418106996],
    [0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843, 21.230051448181193, 15.279233632882423, -33.28821096898486, -0.020331201708508627],
    [-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295, -8.149787010746927, -18.52006565999696, 22.739487099350505, 2.4936055526796523, -3.0467644718982196],
    [2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625, -17.9589318631188, 27.94888452941996, -2.8589982771350235, -8.87285693353063, 12.360567175794303, 0.6433927460157636],
]
_DOP853_B = [0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585, 0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259]
_DOP853_E3 = [-0.18980075407240762, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585, -0.4226823213237919, -0.1521609496625161, 0.20136540080403034, 0.02265179219836082, 0.0]
_DOP853_E5 = [0.01312004499419488, 0.0, 0.0, 0.0, 0.0, -1.2251564463762044, -0.4957589496572502, 1.6643771824549864, -0.35032884874997366, 0.3341791187130175, 0.08192320648511571, -0.022355307863886294, 0.0]


@lru_cache(maxsize=None)
def tableau(method: str):
    if method == "rk4":
        return ([[], [0.5], [0.0, 0.5], [0.0, 0.0, 1.0]], [1 / 6, 1 / 3, 1 / 3, 1 / 6])
    if method == "dop853":
        return ([list(row) for row in _DOP853_A], list(_DOP853_B))
    if method == "radau5":
        r = math.sqrt(6.0)
        A = [[(88 - 7 * r) / 360, (296 - 169 * r) / 1800, (-2 + 3 * r) / 225],
             [(296 + 169 * r) / 1800, (88 + 7 * r) / 360, (-2 - 3 * r) / 225],
             [(16 - r) / 36, (16 + r) / 36, 1 / 9]]
        return A, list(A[-1])
    raise ValueError(f"unknown integration method {method!r} (rk4, dop853 or radau5)")


IMPLICIT = ("radau5",)
# a stiff phase that starts after a mode switch starts with a fast transient: its first step is
# TRANSIENT_RATE / rho (rho the spectral radius of df/dx there) and the steps grow by GROWTH
TRANSIENT_RATE = 0.1
GROWTH = 1.2
ORDER = {"rk4": 4, "dop853": 8, "radau5": 5}


def order(method: str) -> int:
    """The scheme's classical order p (global error O(h^p) on a smooth problem)."""
    tableau(method)                     # raises for an unknown scheme
    return ORDER[method]


def is_implicit(method: str) -> bool:
    return method in IMPLICIT


@lru_cache(maxsize=None)
def dop853_error_weights():
    """(E3, E5): the weights on the 12 stages and f(x+) of DOP853's embedded 3rd- and
    5th-order error estimates (Hairer, Norsett & Wanner, Solving ODEs I, II.10)."""
    return list(_DOP853_E3), list(_DOP853_E5)


def stages(f, x, h, method: str, f0=None):
    """(x+, [k_1..k_s]) of one step of x' = f(x); f0 = f(x) when already known (FSAL).
    Explicit schemes only."""
    if is_implicit(method):
        raise ValueError(f"{method} is implicit: its stages solve equations (steps.py)")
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


def hermite_cubic(ya, da, yb, db, h):
    """(a, b, c, e) of p(s) = a + b s + c s^2 + e s^3, s in [0, 1]: the cubic Hermite
    interpolant of y(0) = ya, y(h) = yb with slopes da, db (dense output between the ends of
    a step; numbers, arrays or CasADi expressions)."""
    return (ya, da * h, -3 * ya - 2 * da * h + 3 * yb - db * h,
            2 * ya + da * h - 2 * yb + db * h)


def hermite_basis(u):
    """(h00, h10, h01, h11)(u): the cubic Hermite basis on [0, 1], p(u) = h00 y0 + h10 h y0'
    + h01 y1 + h11 h y1' for ends y0, y1 and slopes y0', y1' a step h apart."""
    return (2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u, -2 * u ** 3 + 3 * u ** 2,
            u ** 3 - u ** 2)


def step(f, x, h, method: str):
    """One step of x' = f(x) with step h; f maps a state expression to its derivative."""
    return stages(f, x, h, method)[0]
