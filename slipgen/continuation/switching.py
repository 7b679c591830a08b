"""Branch switching at a branch point: the null space of J there is two-dimensional; the new
direction is the null vector orthogonal to the old tangent, followed both ways. The crossing
family is followed in one quantity, chosen by one rule (switch_parameter).
"""
from __future__ import annotations

import numpy as np

from ..errors import SolveError
from ..shooting import Discretisation
from .problem import Branch


def switch_parameter(model, parameter: str) -> str:
    """The quantity a family leaving a branch point is continued in: the forward speed; on a
    branch continued in the forward speed (or for a model without one) the apex height."""
    fwd = model.role("forward_rate")
    if fwd is not None and parameter != fwd:
        return fwd
    return model.role("vertical")


class BranchSwitching:
    """Mixin of Continuation: start points of crossing branches and continuation from them."""

    # -- branch switching ---------------------------------------------------------------------
    def switch_directions(self, special: dict) -> list[tuple[np.ndarray, np.ndarray]]:
        """Start points (w, t) of the branches crossing at a branch point, both directions."""
        prob = self.solver.problem(Discretisation(**special["discretisation"]))
        w = np.array(special["unknowns"], float)
        t_old = np.array(special["tangent"], float)
        _, J = self.residual(prob, w)
        _, s, Vt = np.linalg.svd(J)
        N = Vt[-2:]                      # two-dimensional null space at the branch point
        c = N @ t_old
        t_new = N.T @ np.array([-c[1], c[0]])
        t_new /= np.linalg.norm(t_new)
        return [(w, t_new), (w, -t_new)]

    def run_from(self, prob, w, t, lam_bounds, label="") -> Branch:
        """Continue from (w, t) without an initial solve (branch switching)."""
        ds = self.opt.ds
        res = self.correct(prob, w + ds * t, t)
        if not res.converged:
            raise SolveError(f"branch switching failed: corrector did not converge "
                             f"({res.message})")
        t1 = self.tangent(prob, res.w, t)
        orbit = self.make_point(prob, res.w, t1).orbit
        lam, _ = self.lam(prob, res.w)
        lo, hi = lam_bounds
        to = hi if float(self.lam(prob, res.w)[1] @ t1) >= 0 else lo
        return self.run(orbit, lam, to, t1, label)
