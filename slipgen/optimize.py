"""Optimal gaits and designs: a nonlinear program over the shooting system, solved by IPOPT.

    min_{w, theta}  s f(w, theta)                      s = +1 (minimise) or -1 (maximise)
    subject to      R(w, theta) = 0                    the shooting residual (shooting.py)
                    q_k(w) - v_k = 0                   the fixes (--fix)
                    c(w, theta) >= 0                   physical conditions at every RK node:
                                                       contact force >= 0 in stance, stance leg
                                                       longer than the fully compressed margin,
                                                       feet above ground in flight (one leg),
                                                       each phase's guard > 0 before its event
                    h_j(w, theta) <= V_j               the user's constraints (--constraint)
                    T_k >= T_min,  lo <= theta <= hi   durations, bounds of the free names

theta are the free parameters and the controls (the controls are always unknowns of a gait).
The quantities f, q, h are CasADi expressions of the unknowns: section states, controls and
parameters, the period, the apex energy, the energetics of the stride (energetics.py: control
work from the rest-length switches at the event states, touchdown losses from the impulse map,
damper dissipation from the ledger, cost of transport) and the peak vertical contact force over
the RK nodes (an epigraph variable tau >= lambda_y at every stance node when minimised).
Derivatives are exact: the compiled steps carry their variational Jacobians. IPOPT (CasADi's
nlpsol) solves it with a limited-memory Hessian (the compiled steps have no second derivatives;
--hessian exact builds the same graph on uncompiled SX functions, which CasADi differentiates
twice).
The optimum is then re-solved by Newton as an ordinary orbit (its free names fixed), so the
result is an orbit file like solve's, with the multipliers and the KKT residual beside it.
"""
from __future__ import annotations

import dataclasses
import math
import re
import time

import casadi as ca
import numpy as np

from .codegen import CompiledModel
from .errors import ModelError, SimulationError, SolveError
from .energetics import stride_expressions
from .orbit import DEFAULT_STEP, Orbit, orbit_solver, solve_gait
from .shooting import Discretisation, ShootingProblem

ENERGETIC = ("cost_of_transport", "positive_control_work", "net_control_work",
             "touchdown_loss", "dissipated", "mean_power", "distance", "speed", "stride_time")
OTHER = ("period", "energy", "peak_contact_force")
GUARD_MARGIN = 1e-2       # a guard before its event stays this far (scaled) from zero at the
#                           nodes, so that it does not touch zero between them either (for
#                           touchdown: a foot clearance of 1% of l_0 in flight)
START_MARGIN = 1e-6       # ... and is positive where the phase starts (one point: no dip)
T_MIN = 1e-3              # shortest phase, in units of the time scale
RESIMULATION_TOL = 1e-6   # an optimum whose event-based re-simulation is further off is refused
REFINE = 3                # at most this many halvings of the RK step for the re-simulation
COARSE = 1.25             # re-mesh when a phase needs this many times its RK steps
REMESH = 3                # at most this many re-solves on a mesh fitted to the optimum


class CoarseMesh(SolveError):
    """The optimum does not re-simulate periodic on its mesh."""


@dataclasses.dataclass
class Constraint:
    quantity: str
    op: str        # "<=" or ">="
    value: float

    @property
    def text(self) -> str:
        return f"{self.quantity}{self.op}{self.value:g}"


def parse_constraint(text: str) -> Constraint:
    m = re.match(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=)\s*([^\s]+)\s*$", text)
    if not m:
        raise ModelError(f"--constraint {text!r}: expected QUANTITY<=V or QUANTITY>=V")
    try:
        v = float(m.group(3))
    except ValueError:
        raise ModelError(f"--constraint {text!r}: {m.group(3)!r} is not a number") from None
    if not math.isfinite(v):
        raise ModelError(f"--constraint {text!r}: the bound must be finite")
    return Constraint(m.group(1), m.group(2), v)


def parse_bounds(items: tuple[str, ...]) -> dict[str, tuple[float, float]]:
    """'k_l=5:20' (repeatable, comma-separated) -> {'k_l': (5, 20)}; an empty side is open."""
    out = {}
    for chunk in items:
        for item in chunk.split(","):
            item = item.strip()
            if not item:
                continue
            m = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)=([^:]*):([^:]*)$", item)
            if not m:
                raise ModelError(f"--bound: expected NAME=LO:HI, got {item!r}")
            try:
                lo = float(m.group(2)) if m.group(2).strip() else -np.inf
                hi = float(m.group(3)) if m.group(3).strip() else np.inf
            except ValueError:
                raise ModelError(f"--bound {item!r}: not a number") from None
            if math.isnan(lo) or math.isnan(hi):
                raise ModelError(f"--bound {item!r}: not a number")
            if lo > hi:
                raise ModelError(f"--bound {item!r}: infeasible (lower {lo:g} > upper {hi:g})")
            out[m.group(1)] = (lo, hi)
    return out


# -- quantities as expressions of the unknowns ------------------------------------------------

def contact_forces(prob: ShootingProblem) -> list:
    """Vertical contact forces of the stance legs, raw units, at every stance RK node and at
    the start of every stance phase (a thrust switch makes the force jump there); the
    liftoff ends, where the force is zero, excluded."""
    G = prob.expressions()
    out = []
    for k, j, x_start, Xs in G["segments"]:
        phase = prob.pattern.phases[k]
        if not phase.contact:
            continue
        last = j == prob.disc.segments[k] - 1
        c, s = phase.flags(prob.legs)
        cols = Xs[:, :-1] if last and Xs.shape[1] > 1 and phase.end.kind == "liftoff" else Xs
        if j == 0:
            cols = ca.horzcat(x_start, cols)
        lam = prob.cm.mode("contact_force", c).map(cols.shape[1])(cols, G["p"], s)
        for i, leg in enumerate(prob.legs):
            if leg in phase.contact:
                out.append(lam[2 * i + 1, :].T)
    return out


def guard_conditions(prob: ShootingProblem, k: int, j: int, x_start, Xs, p,
                     last: bool) -> list:
    """The phase's guard kept positive, with a margin, from the phase's start to the RK node
    before its event (a timing-based phase may otherwise start on the wrong side of its guard
    or pass an earlier zero of it, e.g. a second apex in flight, or a foot grazing the
    ground between nodes): apex, thrust and touchdown guards at every node (the touchdown
    margin is a foot clearance of GUARD_MARGIN l_0 in flight); the liftoff guard is the stance
    contact force condition."""
    phase = prob.pattern.phases[k]
    ev = phase.end
    if ev.kind == "liftoff":
        return []
    cols = ([x_start] if j == 0 else []) + \
        [Xs[:, i] for i in range(Xs.shape[1] - (1 if last else 0))]
    if not cols:
        return []
    vals = [prob.pattern.guard(prob.cm, k, x, p) for x in cols]
    margin = [START_MARGIN if j == 0 and i == 0 and ev.kind != "touchdown" else GUARD_MARGIN
              for i in range(len(cols))]
    return [(f"guard {ev.name} before its event",
             ca.horzcat(*vals) / prob.guard_scale(ev) - ca.DM(margin).T)]


def path_conditions(prob: ShootingProblem) -> tuple[list[str], ca.MX]:
    """All physical margins at every RK node (>= 0), with a name per row: the shooting
    problem's path conditions and each phase's guard before its event."""
    G = prob.expressions()
    names, vals = [], []
    for k, j, x_start, Xs in G["segments"]:
        phase = prob.pattern.phases[k]
        last = j == prob.disc.segments[k] - 1
        conds = prob.path_conditions(phase, Xs, G["p"], last) + \
            guard_conditions(prob, k, j, x_start, Xs, G["p"], last)
        for name, v in conds:
            n = v.numel()
            names += [f"{name} in phase {k + 1}, segment {j + 1}, node {i + 1}" for i in range(n)]
            vals.append(ca.reshape(v, n, 1))
    return names, (ca.vertcat(*vals) if vals else ca.MX(0, 1))


def quantity_expr(prob: ShootingProblem, name: str, energetics: dict | None = None):
    """A scalar quantity by name as an expression of (w, pf)."""
    G = prob.expressions()
    m = prob.model
    if name in ENERGETIC:
        return (energetics or stride_expressions(prob))[name]
    if name == "period":
        return ca.sum1(G["w"][prob.i_T])
    if name == "energy":
        return G["energy"]
    if name in prob.z_names:
        return G["w"][prob.i_z][prob.z_names.index(name)]
    if name in prob.free:
        return G["w"][prob.i_u][prob.free.index(name)]
    if name in m.param_names:
        raise ModelError(f"{name} is a fixed parameter here: free it with --free {name}")
    if name in m.state_names:
        raise ModelError(f"state {name} is not free on the apex section "
                         f"(section: {', '.join(prob.z_names)})")
    raise ModelError(f"unknown quantity {name!r}; use a section state "
                     f"({', '.join(prob.z_names)}), a control or free parameter, "
                     f"{', '.join(OTHER)} or {', '.join(ENERGETIC)}")


def check_quantity(model, name: str, free: list[str]) -> None:
    """Refuse an unknown quantity before any work."""
    if name in ENERGETIC or name in OTHER or name in model.control_names or name in free:
        return
    if name in model.state_names:
        return                      # checked against the section once the problem exists
    if name in model.param_names:
        raise ModelError(f"{name} is a fixed parameter here: free it with --free {name}")
    raise ModelError(f"unknown quantity {name!r}; use a section state, a control or free "
                     f"parameter, {', '.join(OTHER)} or {', '.join(ENERGETIC)}")


# -- uncompiled functions, for the exact Hessian ------------------------------------------------

class SymbolicModel:
    """A compiled model's stand-in whose functions are CasADi SX (differentiable to any
    order): the shooting graph on it has an exact Hessian (compiled code has first
    derivatives only)."""

    def __init__(self, cm: CompiledModel):
        self.compiled = cm
        self.model = cm.model
        self.key = cm.key + "+sx"
        self.symbolic = cm.symbolic
        self.functions = cm.symbolic.functions

    def mode(self, name: str, c):
        return self.symbolic.mode(name, c)

    def call(self, name: str, *args):
        return self.compiled.call(name, *args)


def symbolic_steps(cm, modes, method: str, free: tuple[int, ...]) -> dict:
    """{(c, s): the SX one-step map} (steps.step_functions), uncompiled."""
    from .steps import step_functions

    return {(tuple(c), tuple(s)): step_functions(cm, list(c), list(s), method, free)[0]
            for c, s in modes}


# -- the program ------------------------------------------------------------------------------

@dataclasses.dataclass
class Block:
    """One orbit of the program: its shooting problem, fixes and place in the unknowns."""

    prob: ShootingProblem
    fixes: dict[str, float]
    w0: np.ndarray
    pf: np.ndarray
    offset: int = 0


class GaitNLP:
    """The program of one or several orbits of a gait sharing the free names (a design)."""

    def __init__(self, cm: CompiledModel, gait: str, objective: str, sense: str,
                 free: list[str], fixes: list[dict[str, float]], bounds: dict,
                 constraints: list[Constraint], params: dict[str, float] | None = None,
                 seed: Orbit | None = None, hessian: str = "limited-memory",
                 max_iter: int = 500, tol: float = 1e-10, physical: bool = True):
        m = self.model = cm.model
        self.cm, self.gait = cm, gait
        if sense not in ("minimize", "maximize"):
            raise ModelError(f"sense must be minimize or maximize, not {sense!r}")
        if hessian not in ("limited-memory", "exact"):
            raise ModelError(f"--hessian must be limited-memory or exact, not {hessian!r}")
        self.objective, self.sense, self.hessian = objective, sense, hessian
        self.max_iter, self.tol = max_iter, tol
        self.physical = physical         # False: no path conditions (to show they matter)
        self.step = DEFAULT_STEP         # RK step of a re-mesh, in time scales
        # IPOPT's initial barrier: its default for the limited-memory Hessian; with the exact
        # Hessian a large barrier was measured to carry the iterates off to another KKT point
        # (G2, CoT over alpha_0: 41 iterations to CoT 1.01 against 6 to 0.6895 with 1e-4)
        self.mu_init = 1e-1 if hessian == "limited-memory" else 1e-4
        if gait not in m.gaits:
            raise ModelError(f"unknown gait {gait!r} for model {m.name}; known: "
                             f"{', '.join(m.gaits) or 'none'}")
        for i, name in enumerate(free):
            if name in free[:i]:
                raise ModelError(f"--free {name}: given more than once")
            if name in m.state_names:
                raise ModelError(f"--free {name}: a state is not a design variable (free "
                                 f"names are parameters and controls)")
            if name not in m.param_names:
                raise ModelError(f"--free {name}: unknown parameter; parameters of {m.name}: "
                                 f"{', '.join(m.param_names)}")
        self.free_params = tuple(n for n in free if n not in m.control_names)
        self.free = list(m.control_names) + list(self.free_params)
        self.params = dict(params or {})
        for k in self.params:
            m.param(k)              # a free name given here is its start value
        self.bounds = self._bounds(bounds)
        for name in [objective] + [c.quantity for c in constraints]:
            check_quantity(m, name, self.free)
        if objective == "peak_contact_force" and sense == "maximize":
            raise ModelError("maximising the peak contact force is not a smooth program; "
                             "minimise it or bound it with --constraint")
        for c in constraints:
            if c.quantity == "peak_contact_force" and c.op == ">=":
                raise ModelError("peak_contact_force>=V is not a smooth constraint; use <=")
        self.constraints = constraints
        for fx in fixes:
            for k, v in fx.items():
                if k not in m.state_names and k not in self.free and k != "energy":
                    hint = f" (free it with --free {k})" if k in m.param_names else ""
                    raise ModelError(f"cannot fix {k!r}: not a state, a control, a free "
                                     f"parameter or 'energy'{hint}")
                if not math.isfinite(v):
                    raise ModelError(f"--fix {k}={v}: not a finite number")
                if k in self.bounds:
                    lo, hi = self.bounds[k]
                    if not lo <= v <= hi:
                        raise ModelError(f"--fix {k}={v:g} is outside its bound [{lo:g}, {hi:g}]"
                                         ": infeasible")
        self.blocks = [self._block(fx, seed) for fx in fixes]
        self.stats: dict = {}

    def _bounds(self, given: dict) -> dict[str, tuple[float, float]]:
        m = self.model
        out = {}
        for name, (lo, hi) in given.items():
            if name not in self.free:
                raise ModelError(f"--bound {name}: not a free name (free: "
                                 f"{', '.join(self.free)})")
            par = m.param(name)
            if par.lower is not None and hi < par.lower or par.upper is not None and \
                    lo > par.upper:
                raise ModelError(f"--bound {name}={lo:g}:{hi:g} is infeasible: {name} is "
                                 f"declared within [{par.lower}, {par.upper}]")
            lo = max(lo, par.lower) if par.lower is not None else lo
            hi = min(hi, par.upper) if par.upper is not None else hi
            out[name] = (lo, hi)
        for name in self.free_params:
            if name not in out:
                par = m.param(name)
                out[name] = (-np.inf if par.lower is None else par.lower,
                             np.inf if par.upper is None else par.upper)
        return out

    def _block(self, fixes: dict[str, float], seed: Orbit | None) -> Block:
        """A starting orbit (Newton, with the free names at their start values) and its
        unknowns in the layout with the free parameters."""
        m = self.model
        start_params = dict(self.params)
        for name in self.free_params:
            lo, hi = self.bounds[name]
            v = m.param(name).default if seed is None else \
                {**seed.params, **seed.controls}.get(name, m.param(name).default)
            start_params[name] = float(np.clip(self.params.get(name, v), lo, hi))
        need_fix = {k: v for k, v in fixes.items() if k not in self.free_params}
        spec = m.gaits[self.gait]["seed"].get("fix", {})
        # the fixes need not make the system square: then start from the seed's or the
        # gait's own fix
        candidates = [need_fix] + ([dict(seed.fixes)] if seed is not None and seed.fixes
                                   else []) + [dict(spec)]
        start, err = None, None
        for fx in candidates:
            try:
                start = solve_gait(self.cm, self.gait, fx, start_params, seed)
                break
            except (SolveError, ModelError) as e:
                err = e
        if start is None:
            raise SolveError(f"no starting orbit of {m.name} {self.gait}: {err}")
        prob = self._problem(Discretisation(**start.discretisation))
        w0 = np.concatenate([np.asarray(start.unknowns, float),
                             [start_params[n] for n in self.free_params]])
        pf = start.param_vector(m)
        for name in list(fixes):
            if name in m.state_names and name not in prob.z_names:
                prob.fix_expr(name)              # raises: not free on the section
        return Block(prob, dict(fixes), w0, pf)

    def _problem(self, disc: Discretisation) -> ShootingProblem:
        solver = orbit_solver(self.cm, self.gait, free_params=self.free_params)
        if self.hessian == "exact":
            return ShootingProblem(SymbolicModel(self.cm), solver.pattern, disc,
                                   self.free_params, step_builder=symbolic_steps)
        return solver.problem(disc)

    def remesh(self, x: np.ndarray, force: bool = False) -> bool:
        """Give every block the mesh its optimum's phase durations call for (the start
        orbit's mesh is too coarse for a distant optimum; conditions hold only at its nodes):
        the solve's rule for the durations, and unknowns from a timing-based integration of
        the optimum's apex state over its durations; only where that rule asks for more than
        COARSE times the RK steps of a phase (or always, with `force`). True if any mesh
        changed."""
        L = self.layout
        nfp = len(self.free_params)
        theta = x[int(L["offsets"][-1]):int(L["offsets"][-1]) + nfp]
        solver = orbit_solver(self.cm, self.gait, free_params=self.free_params)
        if self.step != DEFAULT_STEP:
            solver = orbit_solver(self.cm, self.gait, free_params=self.free_params,
                                  step=self.step)
        changed = False
        for bi, b in enumerate(self.blocks):
            w = np.concatenate([x[b.offset:b.offset + L["sizes"][bi]], theta])
            p = b.prob.full_params(w, b.pf)
            T = w[b.prob.i_T]
            disc = solver.discretisation_for(T, p)
            old = b.prob.disc
            finer = any(m2 * n2 > COARSE * m1 * n1 for m1, n1, m2, n2 in
                        zip(old.segments, old.steps, disc.segments, disc.steps))
            if disc.key() == old.key() or not (finer or force):
                continue
            x0 = np.asarray(b.prob.start_state(w[b.prob.i_z], p), float)
            prob = self._problem(disc)
            events = [_Time(float(t)) for t in np.cumsum(T)]
            try:
                w2 = solver.guess(prob, _Timed(x0, events), p)
            except SimulationError:
                continue
            b.prob, b.w0, b.pf, changed = prob, w2, p, True
        return changed

    # -- assembly -----------------------------------------------------------------------------
    def build(self):
        """The NLP: x = (w of every block, shared free parameters, tau); returns the pieces."""
        nb = len(self.blocks)
        nfp = len(self.free_params)
        sizes = [b.prob.nw - nfp for b in self.blocks]
        offsets = np.cumsum([0] + sizes)
        epigraph = self.objective == "peak_contact_force"
        nx = int(offsets[-1]) + nfp + (1 if epigraph else 0)
        X = ca.MX.sym("x", nx)
        theta = X[int(offsets[-1]):int(offsets[-1]) + nfp]
        tau = X[-1] if epigraph else None
        lbx, ubx = np.full(nx, -np.inf), np.full(nx, np.inf)
        x0 = np.zeros(nx)
        g, lbg, ubg, gnames, kinds = [], [], [], [], []

        def add(expr, lo, hi, names, kind):
            g.append(expr)
            lbg.append(np.broadcast_to(lo, expr.shape[0]).astype(float))
            ubg.append(np.broadcast_to(hi, expr.shape[0]).astype(float))
            gnames.extend(names)
            kinds.extend([kind] * expr.shape[0])

        f_terms = []
        self._quantities = []
        for bi, b in enumerate(self.blocks):
            prob = b.prob
            b.offset = int(offsets[bi])
            n_own = sizes[bi]
            w = ca.vertcat(X[b.offset:b.offset + n_own], theta)
            x0[b.offset:b.offset + n_own] = b.w0[:n_own]
            x0[int(offsets[-1]):int(offsets[-1]) + nfp] = b.w0[n_own:]
            lbx[b.offset + prob.i_T.start:b.offset + prob.i_T.stop] = \
                T_MIN * prob.scales["length"] / prob.scales["velocity"]
            for k, name in enumerate(prob.free):
                if name in self.bounds and k < len(prob.controls):
                    lo, hi = self.bounds[name]
                    lbx[b.offset + prob.i_u.start + k] = lo
                    ubx[b.offset + prob.i_u.start + k] = hi
            G = prob.expressions()
            wsym, psym = G["w"], G["pf"]
            tag = f"orbit {bi + 1}: " if nb > 1 else ""
            fix_names = list(b.fixes)
            v, R = prob.residual_expr(fix_names)
            Rf = ca.Function("R", [wsym, psym, v], [R])
            add(Rf(w, b.pf, [b.fixes[n] for n in fix_names]), 0.0, 0.0,
                [tag + n for n in prob.equation_names(fix_names)], "equality")
            pn, pv = path_conditions(prob)
            if not self.physical:
                pn, pv = [], ca.MX(0, 1)
            add(ca.Function("c", [wsym, psym], [pv])(w, b.pf), 0.0, np.inf,
                [tag + n for n in pn], "path")
            en = stride_expressions(prob)
            quantities = {}
            for name in {self.objective, *(c.quantity for c in self.constraints)}:
                if name == "peak_contact_force":
                    continue
                expr = quantity_expr(prob, name, en)
                quantities[name] = ca.Function("q", [wsym, psym], [expr])(w, b.pf)
            if "peak_contact_force" in {self.objective, *(c.quantity for c in self.constraints)}:
                lam = ca.vertcat(*contact_forces(prob))
                if lam.shape[0] == 0:
                    raise ModelError("this gait has no stance phase: no contact force")
                quantities["peak_contact_force"] = ca.Function("lam", [wsym, psym], [lam])(
                    w, b.pf)
            self._quantities.append(quantities)
            for c in self.constraints:
                q = quantities[c.quantity]
                lo, hi = (-np.inf, c.value) if c.op == "<=" else (c.value, np.inf)
                n = q.shape[0]
                add(q, lo, hi, [tag + c.text + (f" (node {i + 1})" if n > 1 else "")
                                for i in range(n)], "user")
            if epigraph:
                lam = quantities["peak_contact_force"]
                add(lam - tau, -np.inf, 0.0,
                    [f"{tag}peak contact force >= node {i + 1}" for i in range(lam.shape[0])],
                    "epigraph")
            else:
                f_terms.append(quantities[self.objective])
        for k, name in enumerate(self.free_params):
            lo, hi = self.bounds[name]
            lbx[int(offsets[-1]) + k], ubx[int(offsets[-1]) + k] = lo, hi
        if epigraph:
            # tau starts above every node force
            f0 = ca.Function("f0", [X], [ca.vertcat(*[q["peak_contact_force"]
                                                      for q in self._quantities])])
            x0[-1] = float(np.max(np.asarray(f0(x0)))) * 1.01
            f = tau
        else:
            f = sum(f_terms[1:], f_terms[0]) / nb           # the mean over the orbits
        sign = 1.0 if self.sense == "minimize" else -1.0
        x0 = np.clip(x0, lbx, ubx)
        for q in self._quantities:
            for name, expr in q.items():
                val = np.asarray(ca.Function("q0", [X], [expr])(x0)).ravel()
                if not np.all(np.isfinite(val)):
                    why = " (a gait in place has no distance)" if name in (
                        "cost_of_transport",) else ""
                    raise ModelError(f"{name} is not defined at the starting orbit of "
                                     f"{self.model.name} {self.gait}{why}")
        self.layout = dict(offsets=offsets, sizes=sizes, nx=nx, epigraph=epigraph)
        return dict(X=X, f=sign * f, value=f, g=ca.vertcat(*g), lbg=np.concatenate(lbg),
                    ubg=np.concatenate(ubg), lbx=lbx, ubx=ubx, x0=x0, names=gnames,
                    kinds=kinds)

    def solve(self) -> dict:
        t0 = time.perf_counter()
        N = self.build()
        t_build = time.perf_counter() - t0
        opts = {"print_time": False, "show_eval_warnings": False,
                "ipopt.print_level": 0, "ipopt.sb": "yes",
                "ipopt.tol": self.tol, "ipopt.constr_viol_tol": 1e-10,
                "ipopt.max_iter": self.max_iter, "ipopt.mu_init": self.mu_init,
                "ipopt.hessian_approximation": self.hessian}
        if self.hessian == "exact":
            opts["ipopt.hessian_approximation"] = "exact"
        n_eq = int(np.sum(np.asarray(N["lbg"]) == np.asarray(N["ubg"])))
        if n_eq > N["X"].numel():            # IPOPT would only warn and fail
            raise ModelError(f"over-determined program: {n_eq} equations for "
                             f"{N['X'].numel()} unknowns (fewer --fix, or --free more)")
        nlp = {"x": N["X"], "f": N["f"], "g": N["g"]}
        n_eq = int(np.sum(np.asarray(N["lbg"]) == np.asarray(N["ubg"])))
        n_free = int(np.sum(np.asarray(N["lbx"]) < np.asarray(N["ubx"])))
        if n_eq > n_free:       # IPOPT would refuse it (too few degrees of freedom)
            raise ModelError(f"gait {self.gait}: the fixes leave nothing to optimize "
                             f"({n_eq} equality constraints on {n_free} free unknowns); "
                             f"drop a --fix or --free a parameter")
        try:
            S = ca.nlpsol("optimize", "ipopt", nlp, opts)
        except RuntimeError as e:
            raise SolveError(f"cannot build the program: {str(e).splitlines()[-1]}") from None
        t1 = time.perf_counter()
        try:
            sol = S(x0=N["x0"], lbx=N["lbx"], ubx=N["ubx"], lbg=N["lbg"], ubg=N["ubg"])
        except RuntimeError as e:
            raise SolveError(f"IPOPT failed: {str(e).splitlines()[-1]}") from None
        t_solve = time.perf_counter() - t1
        st = S.stats()
        status = st.get("return_status", "unknown")
        x = np.asarray(sol["x"]).ravel()
        lam_g = np.asarray(sol["lam_g"]).ravel()
        lam_x = np.asarray(sol["lam_x"]).ravel()
        kkt = self.kkt(N, x, lam_g, lam_x)
        evals = {k: int(st.get(f"n_call_{k}", 0)) for k in
                 ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")}
        self.stats = {"status": status, "iterations": int(st.get("iter_count", -1)),
                      "success": bool(st.get("success", False)), "time_s": t_solve,
                      "build_s": t_build, "evaluations": evals,
                      "stride_evaluations": evals["nlp_g"] + evals["nlp_jac_g"]
                      + evals["nlp_f"] + evals["nlp_grad_f"] + evals["nlp_hess_l"],
                      "hessian": self.hessian, **kkt}
        if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level") or \
                not self.stats["success"]:
            raise SolveError(f"IPOPT did not converge: status {status} after "
                             f"{self.stats['iterations']} iterations (KKT residual "
                             f"{kkt['kkt_residual']:.3g}, infeasibility "
                             f"{kkt['primal_infeasibility']:.3g})", self.stats)
        value = float(ca.Function("v", [N["X"]], [N["value"]])(x))
        return dict(x=x, lam_g=lam_g, lam_x=lam_x, N=N, value=value)

    @staticmethod
    def kkt(N, x, lam_g, lam_x) -> dict:
        """First-order optimality of L = f + lam_g' g + lam_x' x (CasADi's signs): the largest
        stationarity, primal infeasibility and complementarity residuals."""
        X = N["X"]
        F = ca.Function("kkt", [X], [N["g"], ca.gradient(N["f"], X), ca.jacobian(N["g"], X)])
        gv, grad, J = (np.asarray(a) for a in F(x))
        gv, grad = gv.ravel(), grad.ravel()
        stat = grad + (J.T @ lam_g if J.size else 0) + lam_x
        lbg, ubg, lbx, ubx = N["lbg"], N["ubg"], N["lbx"], N["ubx"]
        inf = np.concatenate([np.maximum(lbg - gv, 0), np.maximum(gv - ubg, 0),
                              np.maximum(lbx - x, 0), np.maximum(x - ubx, 0), [0.0]])

        def comp(val, lam, lo, hi):
            # lam < 0 pairs with the lower bound, lam > 0 with the upper; a multiplier on an
            # infinite bound counts in full
            lo_part = np.where(np.isfinite(lo), (val - np.where(np.isfinite(lo), lo, 0)) * -lam,
                               -lam)
            hi_part = np.where(np.isfinite(hi), (np.where(np.isfinite(hi), hi, 0) - val) * lam,
                               lam)
            c = np.where(lam < 0, lo_part, hi_part)
            eq = np.isfinite(lo) & (lo == hi)
            return np.where(eq, 0.0, np.abs(c))

        comp_all = np.concatenate([comp(gv, lam_g, lbg, ubg), comp(x, lam_x, lbx, ubx), [0.0]])
        s = float(np.max(np.abs(stat))) if stat.size else 0.0
        return {"stationarity": s, "primal_infeasibility": float(np.max(inf)),
                "complementarity": float(np.max(comp_all)),
                "kkt_residual": max(s, float(np.max(inf)), float(np.max(comp_all)))}

    # -- results -------------------------------------------------------------------------------
    def results(self, sol: dict, floquet: bool = True, check: bool = True,
                energetics: bool = True) -> list[dict]:
        """One orbit record per block, each re-solved by Newton with the free names fixed at
        the optimum, with the program's multipliers and KKT figures."""
        from .energetics import orbit_energetics

        x, lam_g, lam_x, N = sol["x"], sol["lam_g"], sol["lam_x"], sol["N"]
        L = self.layout
        nfp = len(self.free_params)
        theta = x[int(L["offsets"][-1]):int(L["offsets"][-1]) + nfp]
        m = self.model
        out = []
        names, kinds = N["names"], N["kinds"]
        std = orbit_solver(self.cm, self.gait)
        for bi, b in enumerate(self.blocks):
            n_own = L["sizes"][bi]
            w = np.concatenate([x[b.offset:b.offset + n_own], theta])
            p = b.prob.full_params(w, b.pf)
            prob_std = std.problem(b.prob.disc)
            fixes = {k: v for k, v in b.fixes.items() if k not in self.free_params}
            need = prob_std.nw - prob_std.n_eq_base
            if len(fixes) != need:
                G = b.prob.expressions()
                spec = list(m.gaits[self.gait]["seed"].get("fix", {})) or ["energy"]
                fixes = {}
                for name in spec[:need]:
                    val = ca.Function("q", [G["w"], G["pf"]],
                                      [b.prob.fix_expr(name)])(w, b.pf)
                    fixes[name] = float(val) * (b.prob.scales["energy"] if name == "energy"
                                                else 1.0)
            try:
                orbit = std.solve(w[:prob_std.nw], prob_std, p, fixes)
            except SolveError as e:
                raise SolveError(f"the optimum does not re-solve as an orbit: {e}") from None
            if floquet:
                from .floquet import attach, floquet as floquet_of

                attach(orbit, floquet_of(std, orbit, "exact"))
            try:
                if check:
                    orbit.resimulation_residual = std.resimulate(orbit)
                    if not orbit.resimulation_residual <= RESIMULATION_TOL:
                        raise CoarseMesh(
                            f"the optimum ({self.objective} = {sol['value']:.8g}) does not "
                            f"re-simulate periodic (residual {orbit.resimulation_residual:.3g}"
                            f" > {RESIMULATION_TOL:g}) with RK steps of {self.step:g} time "
                            f"scales: the shooting mesh is too coarse for it"
                            + (f"; {self.stats['remesh']}" if "remesh" in self.stats else ""),
                            self.stats)
                if energetics:
                    orbit.energetics = orbit_energetics(self.cm, std.pattern, orbit)
            except SimulationError as e:
                raise SolveError(f"the optimum ({self.objective} = {sol['value']:.8g}) lies on a "
                                 f"physical boundary where the event-based re-simulation fails "
                                 f"({e}); not reported as an orbit", self.stats) from None
            d = orbit.to_dict()
            tag = f"orbit {bi + 1}: " if len(self.blocks) > 1 else ""
            mult = {"equality": {}, "user": [], "path_active": []}
            gv = np.asarray(ca.Function("g", [N["X"]], [N["g"]])(x)).ravel()
            for i, (n, k) in enumerate(zip(names, kinds)):
                if len(self.blocks) > 1 and not n.startswith(tag):
                    continue
                if k == "equality" and n[len(tag):].startswith("fix "):
                    mult["equality"][n[len(tag):]] = float(lam_g[i])
                elif k == "user":
                    mult["user"].append({"constraint": n[len(tag):], "value": float(gv[i]),
                                         "multiplier": float(lam_g[i]),
                                         "active": bool(abs(lam_g[i]) > 1e-8)})
                elif k in ("path", "epigraph") and abs(lam_g[i]) > 1e-8:
                    mult["path_active"].append({"condition": n[len(tag):],
                                                "value": float(gv[i]),
                                                "multiplier": float(lam_g[i])})
            bnd = {}
            for k, name in enumerate(self.free_params):
                j = int(L["offsets"][-1]) + k
                bnd[name] = {"value": float(x[j]), "lower": _finite(N["lbx"][j]),
                             "upper": _finite(N["ubx"][j]), "multiplier": float(lam_x[j]),
                             "active": bool(abs(lam_x[j]) > 1e-8)}
            for k, name in enumerate(b.prob.controls):
                j = b.offset + b.prob.i_u.start + k
                bnd[name] = {"value": float(x[j]), "lower": _finite(N["lbx"][j]),
                             "upper": _finite(N["ubx"][j]), "multiplier": float(lam_x[j]),
                             "active": bool(abs(lam_x[j]) > 1e-8)}
            q = self._quantities[bi][self.objective] if not L["epigraph"] else None
            own = float(ca.Function("q", [N["X"]], [q])(x)) if q is not None else sol["value"]
            d["optimization"] = {
                "objective": self.objective, "sense": self.sense, "value": own,
                "program_value": sol["value"], "free": {n: float(v) for n, v in
                                                         zip(self.free_params, theta)},
                "fixes": dict(b.fixes), "bounds": bnd,
                "constraints": [c.text for c in self.constraints],
                "multipliers": mult, **self.stats,
                "unknowns": int(L["nx"]), "equations": int(len(N["names"])),
            }
            out.append(d)
        return out


@dataclasses.dataclass
class _Time:
    time: float


@dataclasses.dataclass
class _Timed:
    """What ShootingProblem.guess_from_stride reads of a stride: the start and event times."""

    start: np.ndarray
    events: list


def _finite(v):
    return float(v) if np.isfinite(v) else None


def optimize_gait(cm: CompiledModel, gait: str, objective: str, sense: str = "minimize",
                  free: list[str] | tuple = (), fixes: dict | list[dict] | None = None,
                  bounds: dict | None = None, constraints: list[Constraint] | None = None,
                  params: dict | None = None, seed: Orbit | None = None,
                  hessian: str = "limited-memory", max_iter: int = 500,
                  floquet: bool = True, physical: bool = True) -> list[dict]:
    """Optimise a gait (one orbit, or several sharing the free names when `fixes` is a list
    of fix sets); returns one orbit record with an "optimization" entry per orbit."""
    fx = [dict(fixes or {})] if not isinstance(fixes, list) else [dict(f) for f in fixes]
    if not fx:
        raise ModelError("no orbit to optimise")
    nlp = GaitNLP(cm, gait, objective, sense, list(free), fx, dict(bounds or {}),
                  list(constraints or []), params, seed, hessian, max_iter, physical=physical)
    sol = _solve_meshed(nlp)
    for attempt in range(REFINE + 1):
        try:
            return nlp.results(sol, floquet=floquet)
        except CoarseMesh:
            # accuracy by target: halve the RK step until the optimum re-simulates
            if attempt == REFINE:
                raise
            nlp.step /= 2
            if not nlp.remesh(sol["x"], force=True):
                raise
            sol = _solve_meshed(nlp, dict(nlp.stats))
            nlp.stats["step"] = nlp.step
    raise AssertionError("unreachable")


def _solve_meshed(nlp: GaitNLP, before: dict | None = None) -> dict:
    """Solve, then re-mesh for the optimum's durations and re-solve until the mesh stays;
    `before`: statistics of earlier solves, added to this one's."""
    sol = nlp.solve()
    if before:
        for k in ("iterations", "stride_evaluations"):
            nlp.stats[k] += before[k]
    for _ in range(REMESH):
        saved = ([dataclasses.replace(b) for b in nlp.blocks], dict(nlp.stats), nlp.layout,
                 nlp._quantities)
        if not nlp.remesh(sol["x"]):
            break
        try:
            sol2 = nlp.solve()
        except SolveError as e:
            # keep the optimum on the previous mesh; its re-simulation decides
            nlp.blocks, nlp.stats, nlp.layout, nlp._quantities = saved
            nlp.stats["remesh"] = f"the re-solve on a fitted mesh failed ({e})"
            break
        nlp.stats["iterations"] += saved[1]["iterations"]
        nlp.stats["stride_evaluations"] += saved[1]["stride_evaluations"]
        nlp.stats["remeshed"] = saved[1].get("remeshed", 0) + 1
        sol = sol2
    return sol
