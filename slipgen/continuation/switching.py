"""Branch switching. At a branch point of the pattern's own system the null space of J is
two-dimensional; the new direction is the null vector orthogonal to the old tangent, followed
both ways, in one quantity chosen by one rule (switch_parameter).

Where the family leaving a point lives in another pattern (symmetry breaking, period doubling)
the orbit is first written in that pattern (symmetry.Embedding: untie a tied gait, or two
strides as one). There the critical multiplier is +1 and the new system's J has a
two-dimensional null space holding the embedded old tangent and the new family's direction,
taken orthogonal to it. One direction is followed (the other is the mirror image, or the same
orbit half a period later), in the old branch's quantity; a split event's legs are ordered so
that the inserted phases grow along it.
"""
from __future__ import annotations

import numpy as np

from ..errors import SolveError
from ..shooting import Discretisation
from .problem import Branch

SWITCHABLE = {"branch_point", "period_doubling", "symmetry_breaking", "pattern_change"}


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

    def embedded_start(self, special: dict):
        """(continuation in the new pattern, its problem, w, t) for a family leaving a
        symmetry-breaking or period-doubling point, from the orbit written in the new pattern."""
        from ..orbit import orbit_solver
        from ..symmetry import Embedding
        from . import Continuation

        prob = self.solver.problem(Discretisation(**special["discretisation"]))
        w = np.array(special["unknowns"], float)
        t_old = np.array(special["tangent"], float)
        kind = special["switch"]

        def embed(orders=None):
            if kind == "repeat":
                return Embedding.repeat(prob)
            return Embedding.untie(prob, orders, "swap" if kind == "untie_swap" else None)

        E = embed()
        for attempt in range(2):
            w_new = E.unknowns(w, self.p)
            h = 1e-6
            t_emb = (E.unknowns(w + h * t_old, self.p) - E.unknowns(w - h * t_old, self.p)) / (
                2 * h)
            free = tuple(f for f in self.solver.free_params)
            mesh = self.solver.mesh_options
            solver = orbit_solver(self.solver.cm, E.prob.pattern.spec, free_params=free,
                                  **mesh) if free else \
                orbit_solver(self.solver.cm, E.prob.pattern.spec, **mesh)
            new_prob = solver.problem(E.prob.disc)
            cont = Continuation(solver, self.parameter, self.fixes, self.p, self.opt)
            _, J = cont.residual(new_prob, w_new)
            _, _, Vt = np.linalg.svd(J)
            N = Vt[-2:]
            c = N @ (t_emb / np.linalg.norm(t_emb))
            t_new = N.T @ np.array([-c[1], c[0]])
            t_new /= np.linalg.norm(t_new)
            vanish = sorted(new_prob.pattern.may_vanish)
            if not vanish:
                break
            dT = t_new[new_prob.i_T][vanish]
            if abs(dT).max() > 1e-8 and dT[np.argmax(abs(dT))] < 0:
                t_new = -t_new
                dT = -dT
            wrong = [k for k, d in zip(vanish, dT) if d < -1e-8]
            if not wrong or attempt == 1:
                break
            # a group whose later leg would go first: reverse that group's order
            orders = {}
            for k in wrong:
                src = E.phases[k].source
                orders[src] = tuple(reversed(prob.pattern.events[src].legs))
            E = embed(orders)
        return cont, new_prob, w_new, t_new

    def follow_pattern_change(self, special: dict, label: str = "",
                              bounds: tuple[float, float] = (-1e3, 1e3)) -> Branch:
        """The family past a pattern change, in the new pattern (pattern_change.py), from the
        orbit solved there, its new phase growing; in this branch's quantity."""
        from ..orbit import orbit_solver
        from . import Continuation

        free = tuple(self.solver.free_params)
        solver = orbit_solver(self.solver.cm, special["new"], free_params=free) if free else \
            orbit_solver(self.solver.cm, special["new"])
        prob = solver.problem(Discretisation(**special["new_discretisation"]))
        cont = Continuation(solver, self.parameter, self.fixes, self.p, self.opt)
        w = np.array(special["new_unknowns"], float)
        t = np.array(special["new_tangent"], float)
        start = cont.make_point(prob, w, t)
        lam, g = cont.lam(prob, w)
        to = bounds[1] if float(g @ t) >= 0 else bounds[0]
        return cont.run(start.orbit, lam, to, t, label)

    def switch(self, special: dict, parameter: str, label: str) -> list[Branch]:
        """The branches leaving a special point: both ways from a branch point (in
        `parameter`), one way into the new pattern from symmetry breaking or period doubling
        (in this branch's quantity)."""
        from . import Continuation

        if special["switch"] == "pattern":
            return [self.follow_pattern_change(special, label)]
        if special["switch"] == "same":
            prob = self.solver.problem(Discretisation(**special["discretisation"]))
            c2 = Continuation(self.solver, parameter, self.fixes, self.p, self.opt)
            out = []
            for d, (w, t) in enumerate(self.switch_directions(special)):
                out.append(c2.run_from(prob, w, t, (-1e3, 1e3),
                                       label=f"{label} ({'+' if d == 0 else '-'})"))
            return out
        cont, prob, w, t = self.embedded_start(special)
        return [cont.run_from(prob, w, t, (-1e3, 1e3), label=label)]
