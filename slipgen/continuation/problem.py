"""The continuation problem: a shooting problem without the fix on the continuation quantity
lambda, R(w) = 0 with one unknown more than equations; its solutions form a curve with unit
tangent t (J(w) t = 0, |t| = 1). Options, points and branches (and their result files).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..orbit import Orbit, OrbitSolver
from ..shooting import ShootingProblem

SCHEMA = "slipgen.branch/1"
BRANCHES_SCHEMA = "slipgen.branches/1"      # several branches of one run (continue --switch)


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
    locate_tol: float = 1e-8     # special points' bracket in the parameter (located to 1e-6
                                 # the atlas switched at two clustered points fewer)
    limits: bool = True          # stop at physical limits (off: the thesis's unchecked search)
    limit_step: float = 1e-3     # a limit ends the branch once steps this short still cross it
    max_mu_jump: float = 0.3     # largest change of a non-trivial multiplier in one step
    ds_near: float | None = 0.05  # largest step from a point with a non-trivial multiplier
                                 # within near_unit of +1 or -1: a multiplier that crosses and
                                 # returns within one step changes no test's sign (None: no cap)
    near_unit: float = 0.1
    pattern_changes: bool = True  # locate pattern changes (pattern_change.py) and stop there
    coarsen: bool = True         # a mesh coarser than the default where the error allows
                                 # (predictor.COARSEN_*); off: the default mesh or finer only


@dataclasses.dataclass
class Point:
    """A point of a branch: unknowns w, unit tangent t, the parameter's value lam, its
    orbit, test functions, shooting problem and exact Jacobian. `made` is the Orbit or what
    makes it (a function of no arguments), called on the first use of `orbit`: the points a
    special point's location makes are compared by their test functions, and most are never
    asked for their orbit."""
    w: np.ndarray
    t: np.ndarray
    lam: float
    made: Any
    tests: dict[str, float]
    prob: ShootingProblem
    J: np.ndarray | None = None

    @property
    def orbit(self) -> Orbit:
        if callable(self.made):
            self.made = self.made()
        return self.made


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
                "points": [point_dict(o) for o in self.points],
                "special_points": self.special_points, "stop_reason": self.stop_reason,
                "provenance": self.provenance, "stats": self.stats}

    @classmethod
    def from_dict(cls, d: dict) -> "Branch":
        """A branch from its file (to_dict), its points as Orbits."""
        from ..orbit import SCHEMA as ORBIT_SCHEMA

        if d.get("schema") != SCHEMA:
            raise ValueError(f"not a branch file (schema {d.get('schema')!r})")
        pts = [Orbit.from_dict({**o, "schema": ORBIT_SCHEMA}) for o in d["points"]]
        return cls(d["model"], d["gait"], d["parameter"], pts, d.get("special_points", []),
                   d.get("stop_reason", ""), d.get("provenance", {}), d.get("stats", {}))

    def values(self, name: str) -> np.ndarray:
        return np.array([_quantity(o, name) for o in self.points])


def branches_document(model: str, gait: str, parameter: str, branches: list[Branch]) -> dict:
    """The result file of a run that produced several branches."""
    return {"schema": BRANCHES_SCHEMA, "model": model, "gait": gait, "parameter": parameter,
            "branches": [b.to_dict() for b in branches]}


def point_dict(o: Orbit) -> dict:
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


class ContinuationProblem:
    """R, J, lambda and the tangent of one gait family's shooting problems (one per mesh)."""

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
        self.n_points_made = 0      # points through the mesh check (predictor._remesh)
        self._floor_until = -1      # no refinement before this point: it did not help
        self._coarse_until = 0      # no coarser mesh tried before this point (predictor)
        self.on_point = None
        self._last = None
        self._last_lam = None       # (key, lambda, d lambda / dw) of the last point asked

    # -- functions of a problem ----------------------------------------------------------------
    def _fun(self, prob: ShootingProblem):
        key = prob.disc.key()
        if key not in self._funcs:
            F = self.solver.point_function(prob, list(self.fixes))
            self._funcs[key] = (F, self.solver.quantity_function(prob, self.parameter))
        return self._funcs[key]

    def _evaluate(self, prob, w):
        """(R, J, JX, dE) at w from one evaluation (ShootingProblem.point_function); the last
        is reused (corrector, tangent, test functions and monodromy all need it there)."""
        key = (prob.disc.key(), w.tobytes())
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        F, _ = self._fun(prob)
        R, J, JX, dE = F(w, self.p, [self.fixes[k] for k in self.fixes])
        out = (np.array(R, float).ravel(), np.array(J, float),
               np.array(JX, float).reshape(len(prob.section_rows), prob.nw),
               np.array(dE, float).ravel())
        self._last = (key, out)
        return out

    def residual(self, prob, w):
        """R and J at w."""
        return self._evaluate(prob, w)[:2]

    def lam(self, prob, w) -> tuple[float, np.ndarray]:
        """The continuation parameter's value at w and its gradient d lambda / dw (the last
        one kept: the main loop and make_point ask for the same point's)."""
        key = (prob.disc.key(), np.asarray(w, float).tobytes())
        last = self._last_lam
        if last is None or last[0] != key:
            _, L = self._fun(prob)
            v, g = L(w, self.p)
            last = self._last_lam = (key, float(v), np.array(g, float).ravel())
        return last[1], last[2].copy()

    def tangent(self, prob, w, t_prev=None, direction: float = 1.0) -> np.ndarray:
        """Unit null vector of J, oriented along t_prev (or so that lambda moves `direction`).
        With t_prev, from [J; t_prev^T] t = e_n (one LU, 10-15x cheaper than the SVD at these
        sizes; t_prev . t = 1 orients it); by the SVD's last right singular vector where that
        system is singular or nearly (|t| > 1e8: t_prev almost normal to the null space)."""
        _, J = self.residual(prob, w)
        if t_prev is not None:
            e = np.zeros(J.shape[1])
            e[-1] = 1.0
            try:
                t = np.linalg.solve(np.vstack([J, t_prev]), e)
            except np.linalg.LinAlgError:
                t = None
            if t is not None and np.all(np.isfinite(t)) and np.linalg.norm(t) < 1e8:
                return t / np.linalg.norm(t)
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
