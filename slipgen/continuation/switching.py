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
from ..symmetry import zero_phases
from .problem import Branch

SWITCHABLE = {"branch_point", "period_doubling", "symmetry_breaking", "pattern_change"}
DEGENERATE = 1e-9       # singular values of J below this (relative to its largest) span its
                        # null space (a located crossing's own one is always counted)


def null_space(J: np.ndarray, least: int = 2) -> np.ndarray:
    """Orthonormal rows spanning the null space of J (n-1 x n at a regular point): the right
    singular vectors of the singular values below DEGENERATE s_max, at least `least` of them
    (two at a special point: its own crossing)."""
    _, s, Vt = np.linalg.svd(J)
    k = J.shape[1] - J.shape[0] + int(np.sum(s < DEGENERATE * s[0]))
    return Vt[-max(least, k):]


def new_direction(N: np.ndarray, old: list[np.ndarray], where: str) -> np.ndarray:
    """The unit vector of span(N) orthogonal to the old branch's directions `old` (its tangent
    and, where its own system is singular too, its null vectors). At a degenerate point (several
    multipliers crossing at once) N is larger and the old directions take their share; where
    none or more than one direction is left there is no single new family: SolveError."""
    C = np.array([N @ (v / np.linalg.norm(v)) for v in old])
    _, sc, Wt = np.linalg.svd(C)
    r = int(np.sum(sc > 0.5))           # old directions lying in the null space
    free = Wt[r:]
    if len(free) != 1:
        raise SolveError(f"degenerate point ({where}): the null space has dimension {len(N)}, "
                         f"{r} of its directions are the old branch's, leaving {len(free)} new "
                         f"ones" + (" (several families cross here; not followed)"
                                    if len(free) > 1 else ""))
    t = N.T @ free[0]
    t /= np.linalg.norm(t)
    # a sign independent of the SVD's (and of round-off between mirror-image components)
    return -t if t @ np.sqrt(np.arange(1.0, t.size + 1)) < 0 else t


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
        t_new = new_direction(null_space(J), [t_old], f"branch point of {prob.pattern.name}")
        return [(w, t_new), (w, -t_new)]

    def run_from(self, prob, w, t, lam_bounds, label="") -> Branch:
        """Continue from (w, t) without an initial solve (branch switching), within
        lam_bounds both ways: a family that turns back past the value it left from goes on
        (it had stopped there, at a 'parameter bound' equal to its own start)."""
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
        return self.run(orbit, lo if to == hi else hi, to, t1, label)

    def embedded_start(self, special: dict, reorder: bool = False):
        """(continuation in the new pattern, its problem, w, t) for a family leaving a
        symmetry-breaking or period-doubling point, from the orbit written in the new pattern.
        With `reorder`, two strides as one take the events around each zero phase that the new
        direction would run backwards in the other order (Embedding.repeat)."""
        from ..orbit import orbit_solver
        from ..symmetry import Embedding
        from . import Continuation

        prob = self.solver.problem(Discretisation(**special["discretisation"]))
        w = np.array(special["unknowns"], float)
        t_old = np.array(special["tangent"], float)
        kind = special["switch"]

        def embed(orders=None, reorder=frozenset()):
            if kind == "repeat":
                return Embedding.repeat(prob, reorder)
            return Embedding.untie(prob, orders, "swap" if kind == "untie_swap" else None)

        _, J_old = self.residual(prob, w)
        N_old = null_space(J_old, least=1)
        # the old branch's directions: its tangent and, where its own system is singular at
        # this point too (a branch point coinciding), the rest of its null space
        old = [t_old] + (list(N_old) if len(N_old) > 1 else [])
        E = embed()
        for attempt in range(2):
            w_new = E.unknowns(w, self.p)
            h = 1e-6

            def embedded(v):
                return (E.unknowns(w + h * v, self.p) - E.unknowns(w - h * v, self.p)) / (2 * h)

            t_emb = embedded(t_old)
            free = tuple(f for f in self.solver.free_params)
            mesh = self.solver.mesh_options
            solver = orbit_solver(self.solver.cm, E.prob.pattern.spec, free_params=free,
                                  **mesh) if free else \
                orbit_solver(self.solver.cm, E.prob.pattern.spec, **mesh)
            new_prob = solver.problem(E.prob.disc)
            cont = Continuation(solver, self.parameter, self.fixes, self.p, self.opt)
            _, J = cont.residual(new_prob, w_new)
            t_new = new_direction(null_space(J), [t_emb] + [embedded(v) for v in old[1:]],
                                  f"{special['type']} into {new_prob.pattern.name}")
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
            if kind == "repeat" and reorder:
                wrong = zero_phases(w_new[new_prob.i_T], wrong)
                if not wrong:
                    break
                # a zero phase the new family would run backwards: its events the other way
                E = embed(reorder=frozenset(wrong))
                continue
            # a group whose later leg would go first: reverse that group's order
            orders = {}
            for k in wrong:
                src = E.phases[k].source
                orders[src] = tuple(reversed(prob.pattern.events[src].legs))
            E = embed(orders)
        return cont, new_prob, w_new, t_new

    def reordered_start(self, special: dict, w, t, parameter: str):
        """(continuation in `parameter`, problem, w, t) for the family leaving branch point
        `special` along t, where t runs a zero phase that may vanish backwards (feet landing
        together; the family has one foot first): in the pattern with that phase's events
        swapped (Embedding.reorder), the direction orthogonal to the old family there, that
        phase growing; None where t runs no zero phase backwards."""
        from ..orbit import orbit_solver
        from ..symmetry import Embedding
        from . import Continuation

        prob = self.solver.problem(Discretisation(**special["discretisation"]))
        dT = t[prob.i_T]
        wrong = zero_phases(w[prob.i_T], [k for k in sorted(prob.pattern.may_vanish)
                                          if dT[k] < -1e-8])
        if not wrong:
            return None
        E = Embedding.reorder(prob, frozenset(wrong))
        w_new = E.unknowns(w, self.p)
        h = 1e-6
        t_old = np.array(special["tangent"], float)
        t_emb = (E.unknowns(w + h * t_old, self.p) - E.unknowns(w - h * t_old, self.p)) / (2 * h)
        free = tuple(self.solver.free_params)
        mesh = self.solver.mesh_options
        solver = orbit_solver(self.solver.cm, E.prob.pattern.spec, free_params=free, **mesh) \
            if free else orbit_solver(self.solver.cm, E.prob.pattern.spec, **mesh)
        new_prob = solver.problem(E.prob.disc)
        cont = Continuation(solver, parameter, self.fixes, self.p, self.opt)
        _, J = cont.residual(new_prob, w_new)
        t_new = new_direction(null_space(J), [t_emb],
                              f"branch point into {new_prob.pattern.name}")
        if float(np.sum(t_new[new_prob.i_T][wrong])) < 0:
            t_new = -t_new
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
                out.append(self.run_switched(c2, special, prob, w, t, parameter,
                                             label=f"{label} ({'+' if d == 0 else '-'})"))
            return out
        cont, prob, w, t = self.embedded_start(special)
        try:
            return [cont.run_from(prob, w, t, (-1e3, 1e3), label=label)]
        except SolveError as e:
            first = e
        try:
            cont2, prob2, w2, t2 = self.embedded_start(special, reorder=True)
        except SolveError as e:
            raise SolveError(f"{first}; with zero phases' events swapped: {e}") from None
        if prob2.pattern.spec == prob.pattern.spec:
            raise SolveError(f"{first} (no zero phase runs backwards to first order along "
                             f"the new direction: not reordered)") from None
        try:
            return [cont2.run_from(prob2, w2, t2, (-1e3, 1e3), label=label)]
        except SolveError as e:
            raise SolveError(f"{first}; with the events around its zero phases swapped "
                             f"({prob2.pattern.spec}): {e}") from None

    def run_reordered(self, special: dict, w, t, parameter: str,
                      label: str = "") -> Branch | None:
        """The family leaving branch point `special` along t from the pattern with the events
        around its backward-running zero phases swapped (reordered_start); None where t runs
        no zero phase backwards. A failure's message says it was the swapped pattern."""
        try:
            alt = self.reordered_start(special, w, t, parameter)
        except SolveError as e:
            raise SolveError(f"with zero phases' events swapped: {e}") from None
        if alt is None:
            return None
        cont, prob2, w2, t2 = alt
        try:
            return cont.run_from(prob2, w2, t2, (-1e3, 1e3), label=label)
        except SolveError as e:
            raise SolveError(f"with the events around its zero phases swapped "
                             f"({prob2.pattern.spec}): {e}") from None

    def run_switched(self, c2, special: dict, prob, w, t, parameter: str,
                     label: str = "") -> Branch:
        """c2.run_from(prob, w, t); where its corrector fails, run_reordered."""
        try:
            return c2.run_from(prob, w, t, (-1e3, 1e3), label=label)
        except SolveError as e:
            first = e
        try:
            new = self.run_reordered(special, w, t, parameter, label)
        except SolveError as e:
            raise SolveError(f"{first}; {e}") from None
        if new is None:
            raise SolveError(f"{first} (no zero phase runs backwards to first order along "
                             f"this direction: not reordered)")
        return new
