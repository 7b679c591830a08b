"""Pseudo-arclength continuation of gait families, special points and branch switching.

The shooting system without the fix on the continuation quantity, R(w) = 0, has one unknown more
than equations; its solutions form a curve. From a point w_k with unit tangent t_k
(J(w_k) t_k = 0, |t_k| = 1):

    predictor   w~ = w_k + ds t_k
    corrector   Newton on  [R(w); t_k . (w - w~)] = 0,  Jacobian [J(w); t_k^T]

The corrector is a chord iteration on residuals with the previous point's Jacobian (refreshed
only when convergence slows); ds grows by 1.5 after an easy corrector (no refresh, <= 10
iterations) and halves after a failure or when a non-trivial multiplier moves by more than 0.3
(so that closely spaced crossings are resolved, not stepped over; the point rejected so is kept
and taken once the points before it pass the same test). Test
functions along the branch (a sign change brackets a special point, located by Brent's method
(scipy.optimize.brentq) in arclength until the continuation parameter is known to 1e-8):

    fold            d(lambda)/ds                 (the tangent's parameter component)
    branch point    det [J; t^T]                 (J loses rank: another family crosses)
    mu = +1         prod_i (mu_i - 1)            over the non-trivial multipliers of P
    mu = -1         prod_i (mu_i + 1)            (period doubling)

Branch switching at a branch point: the null space of J there is two-dimensional; the new
direction is the null vector orthogonal to the old tangent, followed both ways.

Physical limits (a leg fully compressed, a negative contact force in stance, a foot below
ground where the pattern does not allow it, a non-positive phase duration) stop a branch with
the reason recorded; so do the parameter bounds.

The package follows BifurcationKit.jl's split:

    problem           the continuation problem: options, points, branches and their files,
                      residual, Jacobian, continuation quantity and tangent of a shooting problem
    predictor         pseudo-arclength predictor-corrector with step control and remeshing
    special_points    test functions along a branch, bracketing and location of special points
    switching         branch switching at branch points and the one rule for its parameter
    gait              continue_gait: a gait family (and the branches leaving it) from a model
"""
from __future__ import annotations

from .gait import continue_gait
from .predictor import PredictorCorrector
from .problem import (BRANCHES_SCHEMA, SCHEMA, Branch, ContinuationOptions, ContinuationProblem,
                      Point, branches_document, point_dict)
from .special_points import SpecialPoints, multiplier_jump
from .switching import BranchSwitching, switch_parameter


class Continuation(BranchSwitching, SpecialPoints, PredictorCorrector, ContinuationProblem):
    """Follows one gait family of a model in one quantity (a section state, energy, a control
    or a model parameter): problem, predictor-corrector, special points and switching."""


__all__ = ["BRANCHES_SCHEMA", "SCHEMA", "Branch", "BranchSwitching", "Continuation",
           "ContinuationOptions", "ContinuationProblem", "Point", "PredictorCorrector",
           "SpecialPoints", "branches_document", "continue_gait", "multiplier_jump",
           "point_dict", "switch_parameter"]
