"""Pseudo-arclength continuation of gait families, special points and branch switching.

The shooting system without the fix on the continuation quantity, R(w) = 0, has one unknown more
than equations; its solutions form a curve. From a point w_k with unit tangent t_k
(J(w_k) t_k = 0, |t_k| = 1):

    predictor   w~ = w_k + ds t_k
    corrector   Newton on  [R(w); t_k . (w - w~)] = 0,  Jacobian [J(w); t_k^T]

The corrector is a chord iteration on residuals with the previous point's Jacobian (refreshed
only when convergence slows); ds grows by 1.5 after an easy corrector (no refresh, <= 10
iterations) and halves after a failure or when a non-trivial multiplier moves by more than 0.3
(so that closely spaced crossings are resolved, not stepped over). Test
functions along the branch (a sign change brackets a special point, located by a bracketing
secant (Illinois) in arclength until the continuation parameter is known to 1e-6):

    fold            d(lambda)/ds                 (the tangent's parameter component)
    branch point    det [J; t^T]                 (J loses rank: another family crosses)
    mu = +1         prod_i (mu_i - 1)            over the non-trivial multipliers of P
    mu = -1         prod_i (mu_i + 1)            (period doubling)

Branch switching at a branch point: the null space of J there is two-dimensional; the new
direction is the null vector orthogonal to the old tangent, followed both ways.

Physical limits (a leg fully compressed, a negative contact force in stance, a foot below
ground where the pattern does not allow it, a non-positive phase duration) stop a branch with
the reason recorded; so do the parameter bounds.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import casadi as ca
import numpy as np

from . import __version__
from .calls import NumericFunction
from .energetics import shooting_energetics
from .errors import SolveError
from .floquet import classify, implicit_monodromy, monodromy_exact
from .orbit import Orbit, OrbitSolver
from .shooting import ShootingProblem, newton

SCHEMA = "slipgen.branch/1"


@dataclasses.dataclass
class ContinuationOptions:
    ds: float = 0.05            # initial arclength step (in unknowns' units)
    ds_min: float = 1e-5
    ds_max: float = 0.5
    max_points: int = 200
    tol: float = 1e-10
    max_corrector: int = 8
    floquet: bool = True
    locate: bool = True
    locate_tol: float = 1e-6
    limits: bool = True          # stop at physical limits (off: the thesis's unchecked search)
    limit_step: float = 1e-3     # a limit ends the branch once steps this short still cross it
    max_mu_jump: float = 0.3     # largest change of a non-trivial multiplier in one step


@dataclasses.dataclass
class Point:
    w: np.ndarray
    t: np.ndarray
    lam: float
    orbit: Orbit
    tests: dict[str, float]
    prob: ShootingProblem
    J: np.ndarray | None = None


@dataclasses.dataclass
class Branch:
    """A continued family: its points, special points and why it stopped."""

    model: str
    gait: str
    parameter: str
    points: list[Orbit]
    special_points: list[dict]
    stop_reason: str
    provenance: dict
    stats: dict[str, Any]

    def to_dict(self) -> dict:
        return {"schema": SCHEMA, "model": self.model, "gait": self.gait,
                "parameter": self.parameter,
                "points": [_point_dict(o) for o in self.points],
                "special_points": self.special_points, "stop_reason": self.stop_reason,
                "provenance": self.provenance, "stats": self.stats}

    def values(self, name: str) -> np.ndarray:
        return np.array([_quantity(o, name) for o in self.points])


def _multiplier_jump(a: Point, b: Point) -> float:
    """Largest change between non-trivial multipliers of two points that are near +1 or -1
    (sorted by modulus, capped at modulus 2)."""
    def nt(o):
        if not o.multipliers:
            return np.array([])
        mu = [complex(*m) for m, l in zip(o.multipliers, o.multiplier_labels) if not l]
        return np.array(sorted((min(abs(m), 2.0) * np.exp(1j * np.angle(m)) for m in mu),
                               key=abs))

    x, y = nt(a.orbit), nt(b.orbit)
    if x.size != y.size or x.size == 0:
        return 0.0
    # only moves near +1 or -1 can hide crossings of the test functions
    near = np.minimum.reduce([np.abs(x - 1), np.abs(x + 1), np.abs(y - 1), np.abs(y + 1)]) < 0.5
    return float(np.max(np.abs(x - y)[near])) if np.any(near) else 0.0


def _point_dict(o: Orbit) -> dict:
    d = o.to_dict()
    for k in ("schema", "slipgen_version"):
        d.pop(k, None)
    return d


def _quantity(o: Orbit, name: str) -> float:
    if name == "energy":
        return o.energy
    if name in o.apex:
        return o.apex[name]
    if name in o.controls:
        return o.controls[name]
    return o.params[name]


class Continuation:
    """Follows one gait family of a model in one quantity (a section state, energy, a control
    or a model parameter)."""

    def __init__(self, solver: OrbitSolver, parameter: str, fixes: dict[str, float],
                 p_fixed: np.ndarray, options: ContinuationOptions | None = None):
        self.solver = solver
        self.model = solver.model
        self.parameter = parameter
        self.fixes = dict(fixes)
        self.p = np.asarray(p_fixed, float)
        self.opt = options or ContinuationOptions()
        self._funcs: dict = {}
        self.n_newton = 0
        self.n_points = 0
        self.on_point = None
        self._last = None

    # -- functions of a problem ----------------------------------------------------------------
    def _fun(self, prob: ShootingProblem):
        key = prob.disc.key()
        if key not in self._funcs:
            F = self.solver.residual(prob, list(self.fixes))
            expr = prob.fix_expr(self.parameter)
            if self.parameter == "energy":
                expr = expr * prob.scales["energy"]
            G = prob._graph
            lam = NumericFunction(ca.Function("lam", [G["w"], G["pf"]],
                                              [expr, ca.gradient(expr, G["w"])]))
            self._funcs[key] = (F, lam)
        return self._funcs[key]

    def residual(self, prob, w):
        """R and J at w; the last evaluation is reused (corrector, tangent and test functions
        all need it at the same point)."""
        key = (prob.disc.key(), w.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        F, _ = self._fun(prob)
        R, J = F(w, self.p, [self.fixes[k] for k in self.fixes])
        out = (np.array(R, float).ravel(), np.array(J, float))
        self._last = (key, out)
        return out

    def lam(self, prob, w) -> tuple[float, np.ndarray]:
        _, L = self._fun(prob)
        v, g = L(w, self.p)
        return float(v), np.array(g, float).ravel()

    def tangent(self, prob, w, t_prev=None, direction: float = 1.0) -> np.ndarray:
        """Unit null vector of J, oriented along t_prev (or so that lambda moves `direction`)."""
        _, J = self.residual(prob, w)
        _, _, Vt = np.linalg.svd(J)
        t = Vt[-1]
        if t_prev is not None:
            if t @ t_prev < 0:
                t = -t
        else:
            _, g = self.lam(prob, w)
            if (g @ t) * direction < 0:
                t = -t
        return t / np.linalg.norm(t)

    # -- corrector ------------------------------------------------------------------------------
    def correct(self, prob, w_pred, t, J0=None):
        """Pseudo-arclength corrector; with J0 (the previous point's Jacobian) a chord
        iteration on residuals alone, the Jacobian refreshed only if convergence slows."""
        Fr = self.solver.residual_only(prob, list(self.fixes))
        v = [self.fixes[k] for k in self.fixes]

        def fun(w):
            R, J = self.residual(prob, np.asarray(w, float))
            return np.r_[R, t @ (w - w_pred)], np.vstack([J, t])

        def fun_r(w):
            R = np.array(Fr(w, self.p, v), float).ravel()
            return np.r_[R, t @ (w - w_pred)]

        res = newton(fun, w_pred, tol=self.opt.tol, max_iter=2 * self.opt.max_corrector,
                     feasible=lambda w: bool(np.all(w[prob.i_T] > 0)), fun_r=fun_r,
                     J0=None if J0 is None else np.vstack([J0, t]))
        self.n_newton += res.iterations
        return res

    def solve_at(self, prob, w0, value: float):
        """Newton with the continuation quantity fixed at `value` (start, end, remeshing)."""
        fixes = {**self.fixes, self.parameter: value}
        F = self.solver.residual(prob, list(fixes))
        v = [fixes[k] for k in fixes]
        res = newton(lambda w: F(w, self.p, v), w0, tol=self.opt.tol, max_iter=30,
                     feasible=lambda w: bool(np.all(w[prob.i_T] > 0)))
        self.n_newton += res.iterations
        return res

    # -- points and test functions -----------------------------------------------------------
    def make_point(self, prob, w, t) -> Point:
        lam, g = self.lam(prob, w)
        _, J = self.residual(prob, w)
        tests = {"fold": float(g @ t)}
        sign, logdet = np.linalg.slogdet(np.vstack([J, t]))
        tests["branch_point"] = float(sign * np.exp(min(logdet, 700.0)))
        orbit = self.solver.make_orbit(prob, w, self.p, list(self.fixes),
                                       [self.fixes[k] for k in self.fixes],
                                       {"converged": True})
        orbit.energetics = shooting_energetics(prob, w, self.p)
        point_J = J
        if self.opt.floquet:
            try:
                M = self._monodromy(prob, w, J, orbit)
            except np.linalg.LinAlgError:
                tests["singular"] = 1.0
                return Point(w.copy(), t.copy(), lam, orbit, tests, prob, point_J)
            eg = prob.energy_gradient(w, self.p) if self.model.conservative else None
            mu, labels, stable = classify(self.model, prob, M, eg)
            orbit.multipliers = [[float(m.real), float(m.imag)] for m in mu]
            orbit.multiplier_labels = labels
            orbit.stable = stable
            nt = [m for m, l in zip(mu, labels) if not l]
            tests["mu_plus_one"] = float(np.real(np.prod([m - 1 for m in nt]))) if nt else 1.0
            tests["mu_minus_one"] = float(np.real(np.prod([m + 1 for m in nt]))) if nt else 1.0
        return Point(w.copy(), t.copy(), lam, orbit, tests, prob, point_J)

    def _monodromy(self, prob, w, J, orbit):
        """dP/dz from the residual Jacobian already at hand: its internal rows are G and, when
        every free section state has a periodicity row, those rows are Z - z (so Z_w = J_per +
        [I 0]). Otherwise (conservative models drop one row) from the stride-map function."""
        if prob.periodic_rows != prob.free_section:
            return monodromy_exact(self.solver, orbit)
        n = prob.n_internal
        JZ = J[n:n + len(prob.free_section)].copy()
        JZ[:, prob.i_z] += np.eye(prob.i_z.stop - prob.i_z.start)
        return implicit_monodromy(prob, J[:n], JZ)

    # -- the main loop ----------------------------------------------------------------------------
    def run(self, start: Orbit, lam_from: float, lam_to: float,
            direction_tangent: np.ndarray | None = None, label: str = "") -> Branch:
        t0 = time.perf_counter()
        prob = self.solver.problem_of(start)
        w = np.array(start.unknowns, float)
        direction = 1.0 if lam_to >= lam_from else -1.0
        lo, hi = min(lam_from, lam_to), max(lam_from, lam_to)
        t = self.tangent(prob, w, direction_tangent, direction)
        pts = [self.make_point(prob, w, t)]
        specials: list[dict] = []
        ds = self.opt.ds
        stop = "max_points reached"
        from .deadline import check

        while len(pts) < self.opt.max_points:
            check()
            cur = pts[-1]
            res = self.correct(cur.prob, cur.w + ds * cur.t, cur.t, cur.J)
            if not res.converged:
                ds /= 2
                if ds < self.opt.ds_min:
                    stop = f"step size below {self.opt.ds_min} (corrector failed: {res.message})"
                    break
                continue
            w_new = res.w
            bad = cur.prob.violations(w_new, self.p) if self.opt.limits else []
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
                                    * (w_new - cur.w), bound)
                if end.converged and not (self.opt.limits and
                                          cur.prob.violations(end.w, self.p)):
                    t_end = self.tangent(cur.prob, end.w, cur.t)
                    pts.append(self.make_point(cur.prob, end.w, t_end))
                    self._specials(pts[-2], pts[-1], specials)
                stop = f"parameter bound {self.parameter} = {bound:g}"
                break
            new = self.make_point(cur.prob, w_new, t_new)
            if "singular" in new.tests:
                stop = "singular stride map (event guards degenerate)"
                break
            if ds > 4 * self.opt.ds_min and _multiplier_jump(cur, new) > self.opt.max_mu_jump:
                ds /= 2          # resolve closely spaced crossings instead of stepping over
                continue
            self._specials(cur, new, specials)   # on the same mesh, before any remeshing
            pts.append(self._remesh(new))
            if self.on_point is not None:
                self.on_point(len(pts))
            if res.jacobians == 0 and res.iterations <= 10:   # easy: the chord sufficed
                ds = min(ds * 1.5, self.opt.ds_max)
        self.n_points = len(pts)
        m = self.model
        return Branch(m.name, self.solver.gait, self.parameter, [p.orbit for p in pts], specials,
                      stop, {"slipgen_version": __version__, "model_hash": m.hash,
                             "label": label, "fixes": self.fixes},
                      {"points": len(pts), "newton_iterations": self.n_newton,
                       "time_s": time.perf_counter() - t0,
                       "points_per_second": len(pts) / max(time.perf_counter() - t0, 1e-9)})

    def _remesh(self, pt: Point) -> Point:
        """Re-discretise when the phase durations have drifted from the mesh's step size."""
        prob = pt.prob
        T = pt.w[prob.i_T]
        target = self.solver.discretisation_for(T, self.p if not prob.free else
                                                prob.full_params(pt.w, self.p))
        if target.key() == prob.disc.key():
            return pt
        h_now = T / (np.array(prob.disc.segments) * np.array(prob.disc.steps))
        h_new = T / (np.array(target.segments) * np.array(target.steps))
        if np.all(h_now <= 1.5 * h_new) and np.all(h_now >= 0.5 * h_new):
            return pt
        x0 = prob.start_state(pt.w[prob.i_z], prob.full_params(pt.w, self.p))
        p_full = prob.full_params(pt.w, self.p)
        stride = self.solver.sim.stride(x0, p_full)
        self.solver._rates = self.solver._phase_rates(stride, p_full)
        target = self.solver.discretisation_for(T, p_full)
        new_prob = self.solver.problem(target)
        w0 = new_prob.guess_from_stride(stride, p_full)
        res = self.solve_at(new_prob, w0, pt.lam)
        if not res.converged:
            return pt
        t = self.tangent(new_prob, res.w, None, 1.0)
        # keep the direction of travel in the continuation parameter
        if np.sign(self.lam(new_prob, res.w)[1] @ t) != np.sign(pt.tests["fold"]):
            t = -t
        return self.make_point(new_prob, res.w, t)

    # -- special points -----------------------------------------------------------------------
    def _specials(self, a: Point, b: Point, out: list[dict]) -> None:
        if a.prob.disc.key() != b.prob.disc.key():
            return
        kinds = {"fold": "fold", "branch_point": "branch_point", "mu_plus_one": "mu=+1",
                 "mu_minus_one": "mu=-1"}
        for key, kind in kinds.items():
            if key not in a.tests or key not in b.tests:
                continue
            if np.sign(a.tests[key]) * np.sign(b.tests[key]) < 0:
                sp = self._locate(a, b, key) if self.opt.locate else b
                o = sp.orbit
                # the old branch's direction through the point: the bracket's secant (at a
                # branch point the null space is 2-D, so an SVD tangent there is ambiguous)
                sec = b.w - a.w
                sec = sec / np.linalg.norm(sec) if np.linalg.norm(sec) > 0 else sp.t
                out.append({"type": kind, "parameter": self.parameter, "value": sp.lam,
                            "apex": o.apex, "controls": o.controls,
                            "multipliers": o.multipliers, "stable": o.stable,
                            "unknowns": [float(v) for v in sp.w],
                            "tangent": [float(v) for v in sec],
                            "discretisation": o.discretisation, "orbit": _point_dict(o)})

    def _locate(self, a: Point, b: Point, key: str) -> Point:
        """Bracketing secant (Illinois) in arclength on test function `key` between a and b,
        until the continuation parameter is known to locate_tol (folds: the arclength)."""
        prob = a.prob
        s_lo, s_hi = 0.0, float(np.linalg.norm(b.w - a.w))
        lo_pt, hi_pt = a, b
        f_lo, f_hi = a.tests[key], b.tests[key]
        side = 0
        for _ in range(40):
            if abs(hi_pt.lam - lo_pt.lam) < self.opt.locate_tol and \
                    (key != "fold" or s_hi - s_lo < 1e-8):
                break
            s = s_hi - f_hi * (s_hi - s_lo) / (f_hi - f_lo) if f_hi != f_lo else 0.5 * (
                s_lo + s_hi)
            if not (s_lo < s < s_hi):
                s = 0.5 * (s_lo + s_hi)
            res = self.correct(prob, a.w + s * a.t, a.t, a.J)
            if not res.converged:
                break
            mid = self.make_point(prob, res.w, self.tangent(prob, res.w, a.t))
            fm = mid.tests[key]
            if np.sign(fm) == np.sign(f_lo):
                s_lo, lo_pt, f_lo = s, mid, fm
                if side == -1:
                    f_hi /= 2
                side = -1
            else:
                s_hi, hi_pt, f_hi = s, mid, fm
                if side == 1:
                    f_lo /= 2
                side = 1
        return hi_pt if abs(hi_pt.tests.get(key, 1)) < abs(lo_pt.tests.get(key, 1)) else lo_pt

    # -- branch switching ---------------------------------------------------------------------
    def switch_directions(self, special: dict) -> list[tuple[np.ndarray, np.ndarray]]:
        """Start points (w, t) of the branches crossing at a branch point, both directions."""
        from .shooting import Discretisation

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


def continue_gait(cm, gait: str, parameter: str, start: float, end: float,
                  fixes: dict[str, float] | None = None, params: dict[str, float] | None = None,
                  seed: Orbit | None = None, switch: bool = False, progress: bool = False,
                  **opts) -> list[Branch]:
    """Continue a gait family from parameter = start to end; with `switch`, also every branch
    leaving a branch point of it (one level), both directions."""
    from .orbit import orbit_solver, solve_gait

    model = cm.model
    fixes = dict(fixes or {})
    free = ()
    if parameter in model.param_names and parameter not in model.control_names:
        free = (parameter,)
    solver = orbit_solver(cm, gait, free_params=free) if free else orbit_solver(cm, gait)
    opt = ContinuationOptions(**{k: v for k, v in opts.items()
                                 if k in ContinuationOptions.__dataclass_fields__})
    seed_fixes = {**fixes, parameter: start}
    if free:
        over = {**(params or {}), parameter: start}
        orbit0 = solve_gait(cm, gait, seed_fixes, over, seed, free_params=free)
    else:
        orbit0 = solve_gait(cm, gait, seed_fixes, params, seed)
    p = orbit0.param_vector(model)
    cont = Continuation(solver, parameter, fixes, p, opt)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=opt.max_points, desc=f"{model.name} {gait}", unit="pt", leave=False,
                   file=__import__("sys").stderr)
        cont.on_point = lambda n: bar.update(1)
    main = cont.run(orbit0, start, end, label="main")
    branches = [main]
    if switch:
        for sp in main.special_points:
            if sp["type"] != "branch_point":
                continue
            from .shooting import Discretisation

            prob = solver.problem(Discretisation(**sp["discretisation"]))
            other = "dx" if parameter != "dx" and "dx" in model.state_names else parameter
            c2 = Continuation(solver, other, fixes, p, opt)
            for d, (w, t) in enumerate(cont.switch_directions(sp)):
                try:
                    br = c2.run_from(prob, w, t, (-1e3, 1e3),
                                     label=f"from {sp['type']} at {parameter}="
                                           f"{sp['value']:.6g} ({'+' if d == 0 else '-'})")
                except SolveError:
                    continue
                branches.append(br)
    if bar is not None:
        bar.close()
    return branches
