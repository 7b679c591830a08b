"""Pseudo-arclength predictor-corrector with step control. From a point w_k with tangent t_k:

    predictor   w~ = w_k + ds t_k
    corrector   Newton on  [R(w); t_k . (w - w~)] = 0,  Jacobian [J(w); t_k^T]

The corrector is a chord iteration on residuals with the previous point's Jacobian (refreshed
only when convergence slows), started from the parabola through the last two points in the
plane t_k . (w - w~) = 0 (the same equations: the same point, in fewer iterations); ds grows by
1.5 after an easy corrector (no refresh, <= 10 iterations) and halves after a failure or when a
non-trivial multiplier moves by more than max_mu_jump. A point rejected for such a move is
converged and on the branch: it is kept and taken once the points before it pass the same
test from their side. Physical limits and the parameter bounds stop a branch with the reason
recorded; the mesh is re-discretised when the phase durations drift from its step size.
"""
from __future__ import annotations

import time

import numpy as np

from ..errors import SimulationError

from .. import __version__
from ..newton import newton
from ..orbit import MIN_REFINE, Orbit
from . import pattern_change
from .problem import Branch, Point
from .special_points import ILL_CONDITIONED, multiplier_jump, paired_moves

FLOOR_FACTOR = 100.0   # a point whose mesh error finer steps no longer reduce (the event-based
                       # re-simulation's own error) is kept up to this multiple of the tolerance
FLOOR_SKIP = 10        # points after such a floor before refinement is tried again
NOT_A_MESH_ERROR = 1e-4   # a larger difference from the event-based stride is not the mesh's
                          # (the stride takes other events): no refinement is tried
POLISH_ITER = 3           # chord steps past the corrector's tolerance, towards round-off
COARSEN_KEEP = 1e-2       # a mesh twice as coarse (explicit phases) is kept while the points'
                          # mesh errors stay below this fraction of the accuracy,
COARSEN_MU = 1e-7         # and taken only if the point's multipliers move by less than this
                          # there (relative to max(1, |mu|)); coarsen_below: where it is tried


class PredictorCorrector:
    """Mixin of Continuation: corrector, main loop and remeshing."""

    # -- corrector ------------------------------------------------------------------------------
    def correct(self, prob, w_pred, t, J0=None, w0=None):
        """Pseudo-arclength corrector; with J0 (the previous point's Jacobian) a chord
        iteration on residuals alone, the Jacobian refreshed only if convergence slows. The
        iteration starts from w0 (default w_pred): a guess in the same plane t . (w - w_pred)
        = 0 changes how fast it converges, not the point it converges to."""
        Fr = self.solver.residual_only(prob, list(self.fixes))
        RS = self.solver.residual_summary(prob, list(self.fixes))
        v = [self.fixes[k] for k in self.fixes]

        def fun(w):
            R, J = self.residual(prob, np.asarray(w, float))
            return np.append(R, t @ (w - w_pred)), np.vstack([J, t])

        def fun_r(w):
            R = np.array(Fr(w, self.p, v), float).ravel()
            return np.append(R, t @ (w - w_pred))

        def fun_last(w):        # the step predicted to converge: the summary with it
            R, *summary = RS(w, self.p, v)
            prob.remember_summary(w, self.p, summary)
            return np.append(np.asarray(R, float), t @ (w - w_pred))

        res = newton(fun, w_pred if w0 is None else w0, tol=self.opt.tol,
                     max_iter=2 * self.opt.max_corrector,
                     feasible=prob.feasible, fun_r=fun_r, fun_last=fun_last,
                     J0=None if J0 is None else np.vstack([J0, t]))
        self.n_newton += res.iterations
        res.fun_r = fun_r
        return res

    def polish(self, prob, res):
        """A converged Newton result iterated on towards round-off: chord steps with its last
        Jacobian, kept while each at least halves max |R| (POLISH_ITER at most). On an unstable
        orbit the corrector's tolerance (1e-10), carried through the stride (multipliers of
        1e2-1e4), is most of the orbit's difference from its event-based re-simulation; that is
        not a mesh error, and a finer mesh does not reduce it. Used where the mesh error check
        fails, before any refinement."""
        import scipy.linalg         # here: importing it costs a short `continue` 0.15-0.25 s

        w, J = res.w, res.jacobian
        if J is None or J.shape[0] != J.shape[1]:
            return w
        try:
            lu = scipy.linalg.lu_factor(J, check_finite=True)
        except (ValueError, np.linalg.LinAlgError):
            return w
        R = np.asarray(res.fun_r(w), float).ravel()
        n = float(np.max(np.abs(R)))
        for _ in range(POLISH_ITER):
            w_try = w - scipy.linalg.lu_solve(lu, R)
            if not prob.feasible(w_try):
                break
            R_try = np.asarray(res.fun_r(w_try), float).ravel()
            n_try = float(np.max(np.abs(R_try)))
            if not n_try <= 0.5 * n:
                break
            w, R, n = w_try, R_try, n_try
        return w

    def _accurate_w(self, prob, res):
        """res.w, polished when it misses the accuracy against the event-based stride."""
        err = self._mesh_error(prob, res.w)
        if err is not None and self.solver.accuracy < err < NOT_A_MESH_ERROR:
            return self.polish(prob, res)
        return res.w

    def solve_at(self, prob, w0, value: float, J0=None):
        """Newton with the continuation quantity fixed at `value` (start, end, remeshing); with
        J0 (a nearby point's J on this mesh) chord steps from it, as the corrector does."""
        fixes = {**self.fixes, self.parameter: value}
        F = self.solver.residual(prob, list(fixes))
        Fr = self.solver.residual_only(prob, list(fixes))
        v = [fixes[k] for k in fixes]
        if J0 is not None:
            _, g = self.lam(prob, w0)
            if self.parameter == "energy":         # its fix row is in the energy unit
                g = g / prob.scales["energy"]
            J0 = np.vstack([J0, g])                # the fix row: d lambda / dw

        def fun_r(w):
            return Fr(w, self.p, v)

        res = newton(lambda w: F(w, self.p, v), w0, tol=self.opt.tol, max_iter=30,
                     feasible=prob.feasible, fun_r=fun_r, J0=J0)
        self.n_newton += res.iterations
        res.fun_r = fun_r
        return res

    # -- the main loop ----------------------------------------------------------------------------
    def run(self, start: Orbit, lam_from: float, lam_to: float,
            direction_tangent: np.ndarray | None = None, label: str = "") -> Branch:
        t0 = time.perf_counter()
        self.solver.forget(start)        # the branch from its start alone, not the process's past
        prob = self.solver.problem_of(start)
        w = np.array(start.unknowns, float)
        direction = 1.0 if lam_to >= lam_from else -1.0
        lo, hi = min(lam_from, lam_to), max(lam_from, lam_to)
        t = self.tangent(prob, w, direction_tangent, direction)
        first = self.make_point(prob, w, t)
        pts = [self._record(first, self._mesh_error(prob, w))]
        specials: list[dict] = []
        self.failed_changes: dict[str, str] = {}
        ds = self.opt.ds
        stop = "max_points reached"
        from ..deadline import check

        # points a multiplier jump rejected, nearest last: converged points of the branch
        # beyond cur, each kept (with its step and whether its corrector was easy) until the
        # points before it let it pass the same jump test
        pending: list[tuple[Point, bool]] = []
        discarded = 0                             # made, then not used
        while len(pts) < self.opt.max_points:
            check()
            cur = pts[-1]
            if pending and pending[-1][0].prob.disc.key() != cur.prob.disc.key():
                discarded += len(pending)         # cur was re-meshed: they are on the old mesh
                pending.clear()
            if pending and float(cur.t @ (pending[-1][0].w - cur.w)) <= 0:
                discarded += 1                    # not ahead of cur (the branch turned)
                pending.pop()
                continue
            cap = self._near_unit_step(cur)
            if pending:
                cand, easy = pending[-1]
                dist = float(cur.t @ (cand.w - cur.w))
                if dist <= 4 * self.opt.ds_min or (
                        dist <= cap and multiplier_jump(cur, cand) <= self.opt.max_mu_jump):
                    pending.pop()
                    failed = self._accept(cur, cand, pts, specials)
                    if failed:
                        stop = failed
                        break
                    ds = min(dist * 1.5, self.opt.ds_max) if easy else dist
                    continue
                ds = min(ds, 0.5 * dist)          # a point between cur and it first
            ds = min(ds, cap)
            if self.opt.pattern_changes:
                key = pattern_change.ahead(cur.prob, cur.w, cur.t, ds, self.p,
                                           skip=self.failed_changes)
                if key is not None:
                    stop = self.pattern_change(cur, key, specials) or stop
                    if stop.startswith("pattern change"):
                        break
            res = self.correct(cur.prob, cur.w + ds * cur.t, cur.t, self._J_guess(pts, ds),
                               self._guess(pts, ds))
            if not res.converged:
                ds /= 2
                if ds < self.opt.ds_min:
                    stop = f"step size below {self.opt.ds_min} (corrector failed: {res.message})"
                    break
                continue
            w_new = self._accurate_w(cur.prob, res)
            bad = cur.prob.violations(w_new, self.p) if self.opt.limits else []
            if bad and self.opt.pattern_changes:
                key = pattern_change.ahead(cur.prob, cur.w, cur.t, ds, self.p, w_new,
                                           skip=self.failed_changes)
                if key is not None:
                    stop = self.pattern_change(cur, key, specials) or stop
                    if stop.startswith("pattern change"):
                        break
            if bad:
                if ds > self.opt.limit_step:    # approach the limit with shorter steps
                    ds /= 4
                    continue
                stop = "physical limit: " + "; ".join(f"{n} ({v:.3g})" for n, v in bad[:2])
                break
            t_new = self.tangent(cur.prob, w_new, cur.t)
            lam_new, _ = self.lam(cur.prob, w_new)
            if not (lo - 1e-12 <= lam_new <= hi + 1e-12):
                bound = hi if lam_new > hi else lo      # the end the branch leaves through
                end = self.solve_at(cur.prob, cur.w + (bound - cur.lam) / (lam_new - cur.lam)
                                    * (w_new - cur.w), bound, cur.J)
                if end.converged and not (self.opt.limits and
                                          cur.prob.violations(end.w, self.p)):
                    t_end = self.tangent(cur.prob, end.w, cur.t)
                    pts.append(self._remesh(self.make_point(cur.prob, end.w, t_end)))
                    self._specials(pts[-2], pts[-1], specials)
                stop = f"parameter bound {self.parameter} = {bound:g}"
                break
            new = self.make_point(cur.prob, w_new, t_new)
            if "singular" in new.tests:
                stop = "singular stride map (event guards degenerate)"
                break
            easy = res.jacobians == 0 and res.iterations <= 10   # the chord sufficed
            if ds > 4 * self.opt.ds_min and multiplier_jump(cur, new) > self.opt.max_mu_jump:
                pending.append((new, easy))   # kept for when the points before it are in
                ds /= 2          # resolve closely spaced crossings instead of stepping over
                continue
            failed = self._accept(cur, new, pts, specials)
            if failed:
                stop = failed
                break
            if easy:
                ds = min(ds * 1.5, self.opt.ds_max)
        m = self.model
        return Branch(m.name, self.solver.gait, self.parameter, [p.orbit for p in pts], specials,
                      stop, {"slipgen_version": __version__, "model_hash": m.hash,
                             "label": label, "fixes": self.fixes},
                      {"points": len(pts), "newton_iterations": self.n_newton,
                       "discarded_points": discarded + len(pending),
                       "time_s": time.perf_counter() - t0,
                       "points_per_second": len(pts) / max(time.perf_counter() - t0, 1e-9),
                       **({"pattern_change_failures": dict(self.failed_changes)}
                          if self.failed_changes else {})})

    def _near_unit_step(self, cur: Point) -> float:
        """The largest step from cur (arclength in the unknowns): ds_near where one of its
        non-trivial multipliers lies within near_unit of +1 or -1 (two crossings of +-1 closer
        than a step, a period doubling and its return, leave the test functions' signs as they
        were), else inf; None or 0: no cap. Never below 4 ds_min (shorter steps switch the
        multiplier-jump test off, and a cap of 0 would stall the branch)."""
        if not self.opt.ds_near or not self.opt.floquet:
            return np.inf
        o = cur.orbit
        for m, label in zip(o.multipliers or [], o.multiplier_labels or []):
            if not label and min(abs(complex(*m) - 1), abs(complex(*m) + 1)) < \
                    self.opt.near_unit:
                return max(self.opt.ds_near, 4 * self.opt.ds_min)
        return np.inf

    @staticmethod
    def _guess(pts: list, ds: float) -> np.ndarray | None:
        """The corrector's start for the step ds from the last point c: the parabola
        w(s) = c.w + s c.t + s^2 k through the point before it (k normal to c.t), at s = ds,
        in the arclength plane of the step; None (start at the predictor) where there is no
        point before on the same mesh."""
        if len(pts) < 2 or pts[-2].prob.disc.key() != pts[-1].prob.disc.key():
            return None
        c, b = pts[-1], pts[-2]
        d = b.w - c.w
        sb = float(c.t @ d)
        if not sb < 0:
            return None
        k = (d - sb * c.t) / sb ** 2
        return c.w + ds * c.t + ds ** 2 * k

    @staticmethod
    def _J_guess(pts: list, ds: float) -> np.ndarray | None:
        """The chord iteration's Jacobian for the step ds from the last point c: the exact
        Jacobians of c and of the point b before it extrapolated along the branch,
        J(c) + (J(c) - J(b)) ds / s_b (s_b the arclength from b to c along c.t); J(c) where
        there is no point before on the same mesh."""
        c = pts[-1]
        if len(pts) < 2 or pts[-2].prob.disc.key() != c.prob.disc.key() or \
                pts[-2].J is None or c.J is None:
            return c.J
        b = pts[-2]
        sb = float(c.t @ (c.w - b.w))
        if not sb > 0:
            return c.J
        return c.J + (c.J - b.J) * (ds / sb)

    def _accept(self, cur: Point, new: Point, pts: list, specials: list) -> str | None:
        """new after cur on the branch: the special points between them, then new re-meshed
        and checked against its event-based re-simulation; the branch's stop reason where it
        fails the accuracy, else None (new, re-meshed, appended to pts)."""
        self._specials(cur, new, specials)   # on the same mesh, before any remeshing
        new = self._remesh(new)
        err = new.orbit.stats.get("mesh_error")
        floor = new.orbit.stats.get("mesh_floor", False)
        if err is not None and err > self.solver.accuracy * (FLOOR_FACTOR if floor else 1):
            mu = max((abs(complex(*m)) for m in new.orbit.multipliers or []), default=0.0)
            why = self.solver.event_differences(new.prob, new.w, self.p) if err >= 1e-3 else ""
            return (f"accuracy: the event-based re-simulation leaves this orbit (error "
                    f"{err:.3g}): " + (why or "its events do not follow the pattern's")
                    if err >= 1e-3 else
                    f"accuracy: ill-conditioned stride map (largest multiplier {mu:.3g}): "
                    f"round-off alone, carried through the stride, keeps the orbit "
                    f"{err:.3g} from its event-based re-simulation (tolerance "
                    f"{self.solver.accuracy:g})" if mu > ILL_CONDITIONED else
                    f"accuracy: the mesh error {err:.3g} stays above "
                    f"{self.solver.accuracy:g} after refinement")
        pts.append(new)
        if self.on_point is not None:
            self.on_point(len(pts))
        return None

    def pattern_change(self, cur: Point, key: str, specials: list) -> str | None:
        """Locate the pattern change test `key` predicts from cur, build the adjacent pattern
        and its orbit there (two Newton solves), record the special point; the branch's stop
        reason, or None when it cannot be followed (the branch goes on to its limit)."""
        from ..errors import ModelError, SimulationError, SolveError
        from .problem import point_dict

        prob = cur.prob
        n0 = self.n_newton
        try:
            w = pattern_change.locate(self, prob, cur.w, cur.t, key)
            n1 = self.n_newton
            lam, _ = self.lam(prob, w)
            ch = pattern_change.adjacent(prob, w, self.p, key)
            p_full = prob.full_params(w, self.p)
            new, nprob, w_new, t_new = pattern_change.start_in_new_pattern(self, ch, p_full,
                                                                           lam)
        except (SolveError, ModelError, SimulationError, np.linalg.LinAlgError) as e:
            self.failed_changes[key] = str(e)
            return None
        pt = self.make_point(prob, w, self.tangent(prob, w, cur.t))
        x_new = np.asarray(nprob.start_state(w_new[nprob.i_z], nprob.full_params(w_new, self.p)),
                           float).ravel()
        sec = nprob.section
        mismatch = float(np.max(np.abs(x_new[sec] - ch.x0_new[sec])))
        lam_new, _ = new.lam(nprob, w_new)
        specials.append({
            "type": "pattern_change", "switch": "pattern", "test": ch.test, "kind": ch.kind,
            "old": ch.old, "new": ch.new, "parameter": self.parameter, "value": lam,
            "new_value": lam_new, "mismatch": mismatch,
            "apex": pt.orbit.apex, "controls": pt.orbit.controls,
            "multipliers": pt.orbit.multipliers, "stable": pt.orbit.stable,
            "unknowns": [float(v) for v in w], "tangent": [float(v) for v in pt.t],
            "discretisation": prob.disc.to_dict(), "orbit": point_dict(pt.orbit),
            "solves": 2, "newton_iterations": [n1 - n0, self.n_newton - n1],
            "new_unknowns": [float(v) for v in w_new],
            "new_tangent": [float(v) for v in t_new],
            "new_discretisation": nprob.disc.to_dict()})
        return f"pattern change to {ch.new} at {self.parameter} = {lam:.10g}"

    def _remesh(self, pt: Point) -> Point:
        """Re-discretise when the phase durations have drifted from the mesh's step size, or
        when the point misses the solver's accuracy against its event-based re-simulation (the
        step is then divided by the 8th-order error model, for this and later points; a
        refinement that does not halve the error is undone, and the caller stops there)."""
        err = self._mesh_error(pt.prob, pt.w)
        floor_until = self._floor_until
        acc = self.solver.accuracy
        if self.solver.refine < 1 and not (err is not None and err < COARSEN_KEEP * acc):
            pt, err = self._uncoarsened(pt, err)
        elif self.solver.refine > 1 and err is not None and err < 1e-3 * acc:
            self.solver.refine = max(1.0, self.solver.refine / 2)   # back towards the default
        elif self.opt.coarsen and MIN_REFINE < self.solver.refine <= 1 and err is not None \
                and err < coarsen_below(pt.prob.disc.order) * acc and \
                self.n_points_made >= self._coarse_until:
            pt, err = self._coarsened(pt, err)
        tried = False
        for _ in range(3):
            refine = err is not None and self.solver.accuracy < err < NOT_A_MESH_ERROR and \
                self.n_points_made >= floor_until
            before = self.solver.refine
            if refine:
                tried = True
                f = self.solver.refinement(err)
                if f == 1.0:
                    break
                self.solver.refine *= f
            new = self._rediscretise(pt, refine)
            if new is None or new is pt:
                self.solver.refine = before if refine else self.solver.refine
                break
            err_new = self._mesh_error(new.prob, new.w)
            if refine and (err_new is None or err_new > 0.5 * err):
                self.solver.refine = before          # finer steps do not help here: do not
                self._floor_until = self.n_points_made + FLOOR_SKIP     # retry at once
                break
            pt, err = new, err_new
        if err is not None and err > self.solver.accuracy and (
                tried or self.n_points_made < floor_until):
            pt.orbit.stats["mesh_floor"] = True      # refinement no longer reduces the error
        self.n_points_made += 1
        return self._record(pt, err)

    def _coarsened(self, pt: Point, err: float) -> tuple[Point, float]:
        """(point, mesh error): pt solved again on a mesh twice as coarse (at most 1 /
        MIN_REFINE the default step; OrbitSolver.discretisation_for), where its mesh error
        there stays below COARSEN_KEEP of the accuracy; else pt, and no new try for FLOOR_SKIP
        points. Fewer steps per stride: a cheaper exact Jacobian at every later point."""
        before = self.solver.refine
        self.solver.refine = max(MIN_REFINE, before / 2)
        new = self._rediscretise(pt, True)
        err_new = None if new is None or new is pt else self._mesh_error(new.prob, new.w)
        if err_new is not None and err_new < COARSEN_KEEP * self.solver.accuracy and \
                _multiplier_distance(pt, new) < COARSEN_MU:
            return new, err_new
        self.solver.refine = before
        self._coarse_until = self.n_points_made + FLOOR_SKIP
        return pt, err

    def _uncoarsened(self, pt: Point, err: float | None) -> tuple[Point, float | None]:
        """(point, mesh error) back on the default mesh (refine 1): a coarse mesh's point whose
        error reaches COARSEN_KEEP of the accuracy (or that the event-based stride cannot
        check)."""
        self.solver.refine = 1.0             # for this point and, if it fails, the next
        self._coarse_until = self.n_points_made + FLOOR_SKIP
        new = self._rediscretise(pt, True)
        if new is None or new is pt:
            return pt, err
        return new, self._mesh_error(new.prob, new.w)

    def _rediscretise(self, pt: Point, force: bool) -> Point | None:
        """The point solved again on the mesh discretisation_for gives now (None: failed)."""
        prob = pt.prob
        T = pt.w[prob.i_T]
        p_full = prob.full_params(pt.w, self.p)
        target = self.solver.discretisation_for(T, p_full)
        if target.key() == prob.disc.key():
            return pt
        # h_now / h_new = n_new / n_now, n the steps per phase: compared in integers (in
        # floating point a ratio of exactly 1.5 fell either side with T's round-off)
        n_now = np.array(prob.disc.segments) * np.array(prob.disc.steps)
        n_new = np.array(target.segments) * np.array(target.steps)
        if not force and np.all(2 * n_new <= 3 * n_now) and np.all(2 * n_new >= n_now):
            return pt
        try:       # the point's stride of the mesh check (kept by the solver)
            stride = self.solver.scheduled_stride(prob, pt.w, self.p)[2]
        except SimulationError:
            return None
        self.solver.calibrate(stride, p_full)
        target = self.solver.discretisation_for(T, p_full)
        new_prob = self.solver.problem(target)
        same_layout = list(target.segments) == list(prob.disc.segments)
        res = None
        if same_layout:
            # only the steps per segment change: the unknowns mean what they meant, and the
            # point and its Jacobian on the old mesh start chord steps on the new one
            res = self.solve_at(new_prob, pt.w.copy(), pt.lam, pt.J)
        if res is None or not res.converged:
            w0 = self.solver.guess(new_prob, stride, p_full)
            res = self.solve_at(new_prob, w0, pt.lam)
        if not res.converged:
            return None
        w = self._accurate_w(new_prob, res)
        t = self.tangent(new_prob, w, pt.t if same_layout else None, 1.0)
        # keep the direction of travel in the continuation parameter
        if np.sign(self.lam(new_prob, w)[1] @ t) != np.sign(pt.tests["fold"]):
            t = -t
        return self.make_point(new_prob, w, t)

    def _mesh_error(self, prob, w) -> float | None:
        """The mesh error at w (OrbitSolver.mesh_error; None where the event-based stride
        fails), computed once per point: the accuracy check, the re-meshing and a point kept
        past a multiplier jump all ask for it."""
        key = (prob.disc.key(), np.asarray(w, float).tobytes())
        memo = self.__dict__.setdefault("_mesh_errors", {})
        if key not in memo:
            try:
                memo[key] = self.solver.mesh_error(prob, w, self.p)
            except SimulationError:
                memo[key] = None
            if len(memo) > 64:
                memo.pop(next(iter(memo)))
        return memo[key]

    @staticmethod
    def _record(pt: Point, err: float | None) -> Point:
        pt.orbit.stats["mesh_error"] = err
        if err is None:
            pt.orbit.stats["mesh_note"] = "not checked: the event-based stride does not " \
                                          "follow this orbit"
        return pt


def coarsen_below(order: int) -> float:
    """The mesh error, as a fraction of the accuracy, below which a mesh twice as coarse is
    tried: where the error model of the mesh's order keeps it below COARSEN_KEEP there (a
    check at the event-based stride's floor, ~1e-14, does not grow)."""
    return COARSEN_KEEP / 2.0 ** order


def _multiplier_distance(a: Point, b: Point) -> float:
    """Largest move of a multiplier between a and b relative to max(1, |mu|), the multipliers
    paired by least total move (paired_moves, as multiplier_jump); inf when they cannot be
    compared."""
    x = np.array([complex(*m) for m in a.orbit.multipliers or []])
    y = np.array([complex(*m) for m in b.orbit.multipliers or []])
    if x.size != y.size or x.size == 0:
        return np.inf
    _, d = paired_moves(x, y)
    return float(np.max(d / np.maximum(1.0, np.abs(x))))
