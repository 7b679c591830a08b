"""Test functions along a branch; a sign change between two points brackets a special point,
located by Brent's method in arclength until lambda is known to locate_tol:

    fold            d(lambda)/ds                 (the tangent's parameter component)
    branch point    det [J; t^T]                 (J loses rank: another family crosses)
    mu = +1         prod_i (mu_i - 1)            over the non-trivial multipliers of P
    mu = -1         prod_i (mu_i + 1)            (period doubling; for a 'swap' pattern's
                                                 half stride: symmetry breaking)
    anti = +-1      prod_i (mu_i -+ 1)           over a tied gait's antisymmetric multipliers
                                                 (symmetry breaking)

Each special point records how a family leaving it is reached (`switch`): 'same' (a branch
point of the pattern's own system), 'untie' (tied -> untied, an antisymmetric +1), 'untie_swap'
(tied -> untied half stride, an antisymmetric -1), 'repeat' (period doubling, or a swap gait's
half-stride -1: two strides as one).
"""
from __future__ import annotations

import numpy as np

from ..energetics import shooting_energetics
from ..floquet import SYMMETRY_TOL, classify, implicit_monodromy, trivial_zeros
from ..rk import hermite_basis

ILL_CONDITIONED = 1e4    # a special point whose largest multiplier exceeds this (a stride map
                         # near a coordinate singularity, e.g. a fully compressed leg) is
                         # recorded as unreliable and not switched at
from .problem import Point, point_dict


def paired_moves(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(y reordered, |x - y|): each of x paired with one of y so that the sum of the moves
    is least (an assignment). Where every multiplier's nearest in the other set is a distinct
    one, and nearest back, that pairing is the assignment (each move at its least); only
    otherwise is scipy's linear_sum_assignment called (importing scipy.optimize costs a short
    command 0.15-0.25 s). Pairing by sorted modulus matched the two members of a complex pair
    crosswise whenever their order flipped (a spurious move of 2 |Im mu|); nearest moves alone,
    without a pairing, missed both period doublings of Gan's HP."""
    D = np.abs(x[:, None] - y[None, :])
    jx, jy = np.argmin(D, axis=1), np.argmin(D, axis=0)
    if np.array_equal(jy[jx], np.arange(x.size)):
        cols = jx
    else:
        from scipy.optimize import linear_sum_assignment

        _, cols = linear_sum_assignment(D)
    return y[cols], D[np.arange(x.size), cols]


def multiplier_jump(a: Point, b: Point) -> float:
    """Largest move of a non-trivial multiplier between two points, near +1 or -1 (capped at
    modulus 2), the multipliers paired by least total move (paired_moves: the spurious moves
    of crosswise pairs had halved the step for half the points on Raff & Remy's SLIP and Gan's
    RP)."""
    def nt(o):
        if not o.multipliers:
            return np.array([])
        mu = [complex(*m) for m, l in zip(o.multipliers, o.multiplier_labels) if not l]
        return np.array([min(abs(m), 2.0) * np.exp(1j * np.angle(m)) for m in mu])

    x, y = nt(a.orbit), nt(b.orbit)
    if x.size != y.size or x.size == 0:
        return 0.0
    y, d = paired_moves(x, y)
    # only moves near +1 or -1 can hide crossings of the test functions
    near = np.minimum.reduce([np.abs(x - 1), np.abs(x + 1), np.abs(y - 1), np.abs(y + 1)]) < 0.5
    return float(np.max(d[near])) if np.any(near) else 0.0


class SpecialPoints:
    """Mixin of Continuation: points with their test functions, detection and location."""

    # -- points and test functions -----------------------------------------------------------
    def make_point(self, prob, w, t) -> Point:
        """The point at w with tangent t: its test functions (fold, branch point, and from
        the exact monodromy the multipliers' products at +1 and -1, the antisymmetric ones'
        for a tied gait) now, its orbit (with energetics and multipliers) on first use."""
        lam, g = self.lam(prob, w)
        _, J = self.residual(prob, w)
        w, t = w.copy(), t.copy()
        tests = {"fold": float(g @ t)}
        sign, logdet = np.linalg.slogdet(np.vstack([J, t]))
        tests["branch_point"] = float(sign * np.exp(min(logdet, 700.0)))
        floquet: dict = {}
        p, names, values = self.p, list(self.fixes), [self.fixes[k] for k in self.fixes]

        def orbit():
            o = self.solver.make_orbit(prob, w, p, names, values, {"converged": True})
            o.energetics = shooting_energetics(prob, w, p)
            for k, v in floquet.items():
                setattr(o, k, v)
            return o

        point_J = J
        if self.opt.floquet:
            try:
                M = self._monodromy(prob, w, J)
            except np.linalg.LinAlgError:
                tests["singular"] = 1.0
                return Point(w, t, lam, orbit, tests, prob, point_J)
            eg = prob.energy_gradient(w, self.p, self._evaluate(prob, w)[3]) \
                if self.model.conservative else None
            mu, labels, stable = classify(self.model, M, eg, zeros=trivial_zeros(prob))
            nt = [m for m, l in zip(mu, labels) if not l]
            tests["mu_plus_one"] = _product(nt, 1.0)
            tests["mu_minus_one"] = _product(nt, -1.0)
            tags = None
            if prob.pattern.symmetry == "tied":
                anti = self._antisymmetric(prob, w, M)
                if anti is None:            # no antisymmetric multipliers (a kink)
                    floquet["floquet_note"] = "untied stride map not differentiable (kink)"
                    stable = False if not stable else None
                    tags = ["symmetric"] * len(mu)
                else:
                    mu_a, lab_a = anti
                    nt_a = [m for m, l in zip(mu_a, lab_a) if not l]
                    tests["anti_plus_one"] = _product(nt_a, 1.0)
                    tests["anti_minus_one"] = _product(nt_a, -1.0)
                    stable = stable and all(abs(m) < 1 for m in nt_a)
                    tags = ["symmetric"] * len(mu) + ["antisymmetric"] * len(mu_a)
                    mu = np.r_[mu, mu_a]
                    labels = labels + lab_a
                    order = np.argsort(-np.abs(mu), kind="stable")
                    mu, labels, tags = mu[order], [labels[i] for i in order], \
                        [tags[i] for i in order]
            floquet.update(multipliers=[[float(m.real), float(m.imag)] for m in mu],
                           multiplier_labels=labels, multiplier_symmetry=tags, stable=stable)
        return Point(w, t, lam, orbit, tests, prob, point_J)

    def _antisymmetric(self, prob, w, M_sym):
        """The antisymmetric block's (multipliers, labels) of a tied orbit, from the untied
        system's monodromy; None where the untied map has a kink (no such multipliers)."""
        from ..symmetry import commutator, section_swap, symmetry_bases

        E = self.solver.untied(prob)
        wu = E.unknowns(w, self.p)
        _, _, JG, JZ = (np.array(a, float) for a in E.prob.stride_map_function(wu, self.p))
        M = implicit_monodromy(E.prob, JG, JZ)
        S = section_swap(E.prob)
        if commutator(M, S) > SYMMETRY_TOL:
            return None
        _, Qa = symmetry_bases(S)
        scale = max(1.0, float(np.max(np.abs(M))))
        mu, labels, _ = classify(self.model, Qa.T @ M @ Qa, None, scale=scale,
                                 zeros=trivial_zeros(E.prob) - trivial_zeros(prob))
        return mu, labels

    def _monodromy(self, prob, w, J):
        """dP/dz from the point's Jacobians already at hand (ShootingProblem.monodromy_from)."""
        return prob.monodromy_from(J, self._evaluate(prob, w)[2], w, self.p)

    # -- special points -----------------------------------------------------------------------
    def _specials(self, a: Point, b: Point, out: list[dict]) -> None:
        if a.prob.disc.key() != b.prob.disc.key():
            return
        swap = a.prob.pattern.symmetry == "swap"
        kinds = {"fold": ("fold", None), "branch_point": ("branch_point", "same"),
                 "mu_plus_one": ("mu=+1", None),
                 "mu_minus_one": ("symmetry_breaking", "repeat") if swap else
                 ("period_doubling", "repeat"),
                 "anti_plus_one": ("symmetry_breaking", "untie"),
                 "anti_minus_one": ("symmetry_breaking", "untie_swap")}
        located = {}
        seen = [a, b]           # every point made between a and b, for the next test's bracket
        for key, (kind, switch) in kinds.items():
            if key not in a.tests or key not in b.tests:
                continue
            if np.sign(a.tests[key]) * np.sign(b.tests[key]) < 0:
                # a multiplier through +1 is the fold or branch point in the same step (the
                # stride map's Jacobian minus I is singular there): that point, not located
                # twice
                same = next((located[k] for k in ("branch_point", "fold")
                             if key == "mu_plus_one" and k in located), None)
                self.located_to = abs(b.lam - a.lam)
                if same:
                    sp, self.located_to = same
                else:
                    sp = self._locate(a, b, key, seen) if self.opt.locate else b
                located[key] = (sp, self.located_to)
                o = sp.orbit
                # the old branch's direction through the point: the bracket's secant (at a
                # branch point the null space is 2-D, so an SVD tangent there is ambiguous)
                sec = b.w - a.w
                sec = sec / np.linalg.norm(sec) if np.linalg.norm(sec) > 0 else sp.t
                mu_max = max((abs(complex(*m)) for m in (o.multipliers or [])), default=0.0)
                out.append({"type": kind, "switch": switch,
                            "reliable": bool(mu_max < ILL_CONDITIONED),
                            "multiplier": {"mu_plus_one": 1, "anti_plus_one": 1}.get(
                                key, -1 if "minus" in key else None),
                            "parameter": self.parameter, "value": sp.lam,
                            "located_to": float(self.located_to),
                            "apex": o.apex, "controls": o.controls,
                            "multipliers": o.multipliers, "stable": o.stable,
                            "unknowns": [float(v) for v in sp.w],
                            "tangent": [float(v) for v in sec],
                            "discretisation": o.discretisation, "orbit": point_dict(o)})

    def _locate(self, a: Point, b: Point, key: str, seen: list | None = None) -> Point:
        """Brent's method (scipy.optimize.brentq: inverse quadratic interpolation, secant and
        bisection) in arclength s on test function `key` between a and b, each of its
        evaluations a corrector solve in the plane a.t . (w - a.w) = s, until the bracket is
        narrower than locate_tol in the continuation parameter (folds: 1e-8 in s). The points
        made while locating another test function between a and b (`seen`, extended with
        this location's) narrow the starting bracket: the nearest of them on either side of
        the first sign change (where two special points coincide, as HP's branch point and
        period doubling at y = 1 + pi^2 / 40, the second is located at once). The result is
        the bracket's end with the smaller |test|; self.located_to the bracket's width in the
        parameter."""
        from scipy.optimize import brentq

        prob = a.prob
        made = {0.0: a, float(np.linalg.norm(b.w - a.w)): b}    # s -> point, every evaluation
        seen = [a, b] if seen is None else seen
        known = sorted((float(a.t @ (pt.w - a.w)), pt) for pt in seen
                       if pt.tests.get(key) is not None and pt.prob is prob)
        for (s0, p0), (s1, p1) in zip(known, known[1:]):
            if 0.0 <= s0 < s1 <= max(made) and np.sign(p0.tests[key]) == np.sign(a.tests[key]) \
                    and np.sign(p1.tests[key]) == np.sign(b.tests[key]):
                made = {s0: p0, s1: p1}
                break
        s_lo, s_hi = min(made), max(made)
        g = self.lam(prob, a.w)[1]
        # |d lambda / ds| <= |g| / (a.t . t), about |g| over a continuation step: a bracket
        # narrower than this in s is (about) narrower than locate_tol in lambda; located_to
        # reports the bracket reached
        xtol = self.opt.locate_tol / max(1.0, float(np.linalg.norm(g)))
        if key == "fold":
            xtol = min(xtol, 1e-8)
        stalled = 0

        def test(s):
            nonlocal stalled
            if s in made:
                return made[s].tests[key]
            lo_, hi_ = _bracket(made, s)
            near = min(made.items(), key=lambda kv: abs(kv[0] - s))[1]
            res = self.correct(prob, a.w + s * a.t, a.t,
                               near.J if near.J is not None else a.J,
                               _bracket_guess(a, lo_, hi_, s))
            if not res.converged:
                raise _Stop
            mid = self.make_point(prob, res.w, self.tangent(prob, res.w, a.t))
            if key not in mid.tests or not np.isfinite(mid.tests[key]):
                raise _Stop              # undefined there (a kink of the untied map)
            made[s] = mid
            seen.append(mid)
            # outside the bracket three times running: the corrector lands on the same
            # orbits whatever s is (near a branch point the arclength plane cuts both
            # crossing families), as far as it goes; not where lambda turns inside the
            # bracket (a fold there: the fold test's sign differs at its ends)
            turns = np.sign(lo_.tests.get("fold", 1.0)) != np.sign(hi_.tests.get("fold", 1.0))
            if turns or min(lo_.lam, hi_.lam) < mid.lam < max(lo_.lam, hi_.lam):
                stalled = 0
            else:
                stalled += 1
                if stalled == 3:
                    raise _Stop
            return mid.tests[key]

        try:
            brentq(test, s_lo, s_hi, xtol=xtol, rtol=4 * np.finfo(float).eps, maxiter=40)
        except (_Stop, RuntimeError):    # RuntimeError: no convergence in maxiter
            pass
        lo_pt, hi_pt = _final_bracket(made, key)
        self.located_to = abs(hi_pt.lam - lo_pt.lam)
        return hi_pt if abs(hi_pt.tests.get(key, 1)) < abs(lo_pt.tests.get(key, 1)) else lo_pt


class _Stop(Exception):
    """A location that cannot go on (corrector failure, an undefined test, a stall)."""


def _bracket(made: dict, s: float):
    """(lo, hi): the made points nearest s on its two sides (brentq's bracket: it keeps a
    sign change between them, and every point it made outside)."""
    lo = max((t for t in made if t < s), default=min(made))
    hi = min((t for t in made if t > s), default=max(made))
    return made[lo], made[hi]


def _final_bracket(made: dict, key: str):
    """The two adjacent made points (in s) of opposite test signs that are nearest each other
    in the parameter; a point where the test is exactly 0 twice (a bracket of width 0)."""
    pts = sorted(made.items(), key=lambda kv: kv[0])
    zero = next((pt for _, pt in pts if pt.tests[key] == 0), None)
    if zero is not None:
        return zero, zero
    best = None
    for (s0, p0), (s1, p1) in zip(pts, pts[1:]):
        if np.sign(p0.tests[key]) * np.sign(p1.tests[key]) <= 0 and (
                best is None or abs(p1.lam - p0.lam) < abs(best[1].lam - best[0].lam)):
            best = (p0, p1)
    return best if best is not None else (pts[0][1], pts[-1][1])


def _bracket_guess(a: Point, p0: Point, p1: Point, s: float) -> np.ndarray:
    """The corrector's start in its plane a.t . (w - a.w) = s between the bracket's ends p0
    and p1 (at sigma_i = a.t . (p_i.w - a.w)): the cubic Hermite interpolant of the branch
    w(sigma), its slopes dw/dsigma = p.t / (a.t . p.t), or the chord where the branch turns
    inside the bracket (|a.t . p.t| < 1/2). Either lies in that plane (it interpolates a
    function linear in w exactly), so it changes the corrector's iterations, not its point."""
    t = a.t
    s0, s1 = float(t @ (p0.w - a.w)), float(t @ (p1.w - a.w))
    c0, c1 = float(t @ p0.t), float(t @ p1.t)
    if not s1 != s0:
        return a.w + s * t
    u = (s - s0) / (s1 - s0)
    if min(abs(c0), abs(c1)) < 0.5:
        return p0.w + u * (p1.w - p0.w)
    h = s1 - s0
    h00, h10, h01, h11 = hermite_basis(u)
    return h00 * p0.w + h10 * h * p0.t / c0 + h01 * p1.w + h11 * h * p1.t / c1


def _product(mu, at: float) -> float:
    """prod_i (mu_i - at): changes sign where a real multiplier crosses `at` (1 for none)."""
    return float(np.real(np.prod([m - at for m in mu]))) if len(mu) else 1.0
