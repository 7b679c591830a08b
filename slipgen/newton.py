"""Damped Newton with Armijo backtracking, chord steps and Broyden updates (square systems),
Gauss-Newton for overdetermined ones: the corrector of orbit solves and continuation."""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np


@dataclasses.dataclass
class NewtonResult:
    w: np.ndarray
    converged: bool
    iterations: int
    residual: float
    history: list[float]
    time: float
    message: str = ""
    jacobians: int = 0
    jacobian: np.ndarray | None = None   # the last (Broyden-updated) Jacobian, for reuse


def newton(fun, w0: np.ndarray, tol: float = 1e-10, max_iter: int = 30,
           names: list[str] | None = None, feasible=None, fun_r=None,
           J0: np.ndarray | None = None, fun_last=None) -> NewtonResult:
    """Damped Newton with exact Jacobian and Armijo backtracking on ||R||_2.

    fun(w) -> (R, J). With fun_r(w) -> R (a residual without its Jacobian, ~10x cheaper) the
    iteration is a quasi-Newton method: one Jacobian (J0, or fun at w0), improved by a good
    Broyden update after every step, is used while each step at least halves ||R||; otherwise
    the Jacobian is re-evaluated at the current point (a full Newton step). fun_last(w) -> R is
    the same residual computing what the caller needs at the solution as well; it replaces
    fun_r for a step that the last contraction rate predicts to converge. Square systems use
    LU, non-square ones least squares (always full Newton). A step to a point that is not
    `feasible` (e.g. a negative phase duration) is shortened like a rejected one.
    """
    from .deadline import check

    t0 = time.perf_counter()
    w = np.array(w0, float)
    n_jac = 0
    if fun_r is not None and J0 is not None:
        R, J = np.asarray(fun_r(w), float).ravel(), np.array(J0, float)
    else:
        R, J = (np.array(a, float) for a in fun(w))
        R = R.ravel()
        n_jac += 1
    square = J.shape[0] == J.shape[1]
    chord = fun_r is not None and square
    hist = [float(np.abs(R).max())]
    it = 0
    msg = ""
    fresh = not (fun_r is not None and J0 is not None)   # J belongs to the current w
    checked = False                                      # J is known to be finite
    rate = None                                          # last contraction of max |R|
    while hist[-1] > tol and it < max_iter:
        check()
        it += 1
        if not np.isfinite(R).all():
            msg = "non-finite residual or Jacobian"
            break
        dw = None
        if checked or np.isfinite(J).all():
            checked = True
            try:
                dw = np.linalg.solve(J, -R) if square else np.linalg.lstsq(J, -R, rcond=None)[0]
            except (np.linalg.LinAlgError, ValueError):
                dw = None
            if dw is not None and not np.isfinite(dw).all():
                dw = None
        if dw is None:
            if not fresh:      # a reused or updated Jacobian that fails: evaluate it here
                R, J = (np.array(a, float) for a in fun(w))
                R = R.ravel()
                n_jac += 1
                checked, rate, fresh = False, None, True
                it -= 1
                continue
            msg = ("singular Jacobian" if np.isfinite(J).all()
                   else "non-finite residual or Jacobian")
            break
        n0 = math.sqrt(R @ R)              # ||R||_2 (numpy's norm of a vector)
        alpha = 1.0
        J_try = None
        last = fun_last is not None and rate is not None and hist[-1] * rate <= tol
        while True:
            w_try = w + alpha * dw
            if chord:
                R_try = np.asarray((fun_last if last else fun_r)(w_try), float).ravel()
            else:
                R_try, J_try = (np.array(a, float) for a in fun(w_try))
                R_try = R_try.ravel()
                n_jac += 1
            with np.errstate(over="ignore", invalid="ignore"):   # a diverging trial step
                n1 = math.sqrt(R_try @ R_try)
            ok = feasible is None or feasible(w_try)
            if ok and np.isfinite(n1) and n1 <= (1 - 1e-4 * alpha) * n0:
                break
            alpha *= 0.5
            # a Jacobian from elsewhere (J0: a neighbour's) whose full step fails is
            # replaced at once; an updated one of this solve gets one halving first
            if alpha < 1e-6 or (chord and not fresh and alpha < (0.6 if it == 1 else 0.3)):
                break
        accepted = ok and np.isfinite(n1) and n1 <= (1 - 1e-4 * alpha) * n0
        if chord and (not accepted or n1 > 0.5 * n0):
            if accepted:
                w, R = w_try, R_try
                hist.append(float(np.abs(R).max()))
            if fresh and not accepted:
                msg = "line search failed (no descent within positive phase durations)"
                break
            R, J = (np.array(a, float) for a in fun(w))      # refresh the Jacobian here
            R = R.ravel()
            n_jac += 1
            checked, rate = False, None
            fresh = True
            continue
        if not accepted:
            msg = "line search failed (no descent within positive phase durations)"
            break
        if not chord:
            J, checked = J_try, False
        else:
            # good Broyden: J <- J + (dR - J dw) dw^T / dw^T dw, so the chord steps converge
            # superlinearly without new Jacobians
            s_ = w_try - w
            J += np.outer(R_try - R - J @ s_, s_ / float(s_ @ s_))
            fresh = False
        w, R = w_try, R_try
        hist.append(float(np.abs(R).max()))
        rate = hist[-1] / hist[-2] if hist[-2] > 0 else None
    converged = hist[-1] <= tol
    if not converged and not msg:
        msg = f"no convergence in {max_iter} iterations"
    if not converged and names is not None and np.isfinite(R).all():
        msg += f"; largest residual in {names[int(np.argmax(np.abs(R)))]}"
    return NewtonResult(w, converged, it, hist[-1], hist, time.perf_counter() - t0, msg, n_jac,
                        J)
