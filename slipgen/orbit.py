"""Periodic orbits: the solve driver (seeds, fixes, two-stage transfer) and the Orbit record.

A gait family is one-dimensional: the shooting system has one unknown more than equations, and
each --fix NAME=V adds one equation (a section state, a control, a freed parameter, or the apex
energy). The solve is damped Newton on the square system with the exact Jacobian.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from . import __version__, rk
from .codegen import CompiledModel
from .errors import ModelError, SimulationError, SolveError
from .hybrid import HybridPattern, pattern_for
from .modelinfo import NumericModel as Model
from .newton import newton
from .shooting import Discretisation, ShootingProblem
from .simulate import Simulator

SCHEMA = "slipgen.orbit/1"

DEFAULT_STEP = 0.05       # DOP853 step, in units of the model's time scale sqrt(l/g)
DEFAULT_ACCURACY = 1e-9   # the orbit against its event-based re-simulation, relative on the
                          # section state: the shooting mesh is refined until it holds
MAX_REFINEMENTS = 4
MAX_REFINE = 16.0         # the mesh step is never divided by more than this
MIN_REFINE = 0.5          # nor multiplied by more than 1 / this (continuation coarsens the
                          # explicit phases' mesh where its error sits far below the accuracy)
IMPLIED_TOL = 1e-6        # an implied periodicity row missed by more: not an orbit
DEFAULT_SEGMENTS = 0.5    # shooting segments per unit time scale (at least one per phase)
STABLE_RATE = 0.6         # largest rho * h for the explicit scheme (DOP853 is stable to ~4)
STIFF_FACTOR = 8.0        # a phase whose default explicit step the stability bound cuts by
                          # more than this factor is integrated by the implicit scheme
IMPLICIT_METHOD = "radau5"
IMPLICIT_STEP = 0.1       # its step, in units of sqrt(l/g) (at the default step)
SIMULATE_IMPLICIT = False  # the event-based checks by the implicit scheme too (OrbitSolver.schemes)


def gait_pattern(model: Model, gait: str) -> HybridPattern:
    """A shipped gait's pattern, or the pattern of an event list ('events:...', the gait name of
    a family the tool found)."""
    if gait in model.gaits:
        return pattern_for(model, model.gaits[gait]["pattern"])
    if gait.startswith("events:"):
        return pattern_for(model, gait)
    raise ModelError(f"unknown gait {gait!r} for model {model.name}; known: "
                     f"{', '.join(model.gaits) or 'none'}")


@dataclasses.dataclass
class Orbit:
    """A periodic orbit with everything needed to re-simulate, continue or analyse it."""

    model: str
    model_hash: str
    gait: str
    pattern: str
    params: dict[str, float]
    controls: dict[str, float]
    apex: dict[str, float]
    events: list[dict]
    period: float
    residual: float
    energy: float
    stats: dict[str, Any]
    unknowns: list[float]
    discretisation: dict
    fixes: dict[str, float]
    multipliers: list[list[float]] | None = None
    stable: bool | None = None
    multiplier_labels: list[str] | None = None
    resimulation_residual: float | None = None
    energetics: dict | None = None       # energetics.py: the stride's energy ledger
    multiplier_symmetry: list[str] | None = None          # tied gaits (full-state analysis)
    full_stride_multipliers: list[list[float]] | None = None   # swap gaits: mu^2
    floquet_note: str | None = None        # why part of the Floquet analysis is not given

    def to_dict(self) -> dict:
        """The orbit file's fields (a shallow view: nested values are the orbit's own)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["schema"] = SCHEMA
        d["slipgen_version"] = __version__
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "orbit file") -> "Orbit":
        """An Orbit from an orbit file's JSON, its fields' types checked (`source` names the
        file in errors)."""
        if not isinstance(d, dict):
            raise ModelError(f"{source}: not an orbit file (a JSON {type(d).__name__}, not an "
                             f"object)")
        if d.get("schema") != SCHEMA:
            raise ModelError(f"{source}: not an orbit file (schema {d.get('schema')!r}, "
                             f"expected {SCHEMA!r})")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        missing = [f.name for f in dataclasses.fields(cls) if f.name not in d
                   and f.default is dataclasses.MISSING]
        if missing:
            raise ModelError(f"{source}: orbit file lacks {', '.join(missing)}")
        d = {"model_hash": "", "pattern": "", "controls": {}, "events": [], "period": 0.0,
             "residual": 0.0, "energy": 0.0, "stats": {}, "discretisation": None, "fixes": {},
             **d}

        def bad(field, what):
            raise ModelError(f"{source}: field {field!r} must be {what}")

        def number(v):
            return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)

        for k in ("model", "gait"):
            if not isinstance(d[k], str):
                bad(k, "a string")
        for k in ("params", "controls", "apex", "fixes"):
            if not isinstance(d[k], dict) or not all(number(v) for v in d[k].values()):
                bad(k, "an object of finite numbers")
        if not isinstance(d["unknowns"], list) or not all(number(v) for v in d["unknowns"]):
            bad("unknowns", "a list of finite numbers")
        disc = d["discretisation"]
        if not (isinstance(disc, dict) and set(disc) <= {"segments", "steps", "method", "methods",
                                                    "first"}
                and all(isinstance(disc.get(k), list) and disc[k] and
                        all(isinstance(n, int) and not isinstance(n, bool) and n > 0
                            for n in disc[k]) for k in ("segments", "steps"))
                and isinstance(disc.get("method", "rk4"), str)
                and (disc.get("methods") is None or (
                    isinstance(disc["methods"], list) and len(disc["methods"]) ==
                    len(disc["segments"]) and all(isinstance(m, str) for m in disc["methods"])))
                and (disc.get("first") is None or (
                    isinstance(disc["first"], list) and len(disc["first"]) ==
                    len(disc["segments"]) and all(number(q) and 0 < q <= 1
                                                  for q in disc["first"])))):
            bad("discretisation", "an object with lists of positive integers 'segments' and "
                                  "'steps', a 'method' and optionally per-phase 'methods' and "
                                  "'first' (fractions in (0, 1])")
        return cls(**{k: v for k, v in d.items() if k in fields})

    @classmethod
    def read(cls, path, model: Model | None = None) -> "Orbit":
        """An orbit file, checked against `model` (its name, gait, states and parameters)
        when given."""
        from .io import read_json

        orbit = cls.from_dict(read_json(path), str(path))
        if model is not None:
            if orbit.model != model.name:
                raise ModelError(f"{path} is an orbit of model {orbit.model}, not "
                                 f"{model.name}")
            orbit.check(model, str(path))
        return orbit

    def check(self, model: Model, source: str = "orbit file") -> None:
        """The orbit's names fit `model`: its gait (a shipped one, or an event list the model's
        legs can follow), every state and every parameter."""
        if self.gait.startswith("events:"):
            try:
                gait_pattern(model, self.gait)
            except ModelError as e:
                raise ModelError(f"{source}: {e}") from None
        elif self.gait not in model.gaits:
            raise ModelError(f"{source}: gait {self.gait!r} is not a gait of model "
                             f"{model.name} (known: {', '.join(model.gaits) or 'none'})")
        for what, have, need in (("apex states", set(self.apex), set(model.state_names)),
                                 ("parameters and controls", {*self.params, *self.controls},
                                  set(model.param_names))):
            if have != need:
                diff = sorted(need - have) or sorted(have - need)
                raise ModelError(f"{source}: its {what} do not match model {model.name} "
                                 f"({'missing' if need - have else 'unknown'}: "
                                 f"{', '.join(diff)})")

    def apex_vector(self, model: Model) -> np.ndarray:
        return np.array([self.apex[n] for n in model.state_names], float)

    def param_vector(self, model: Model) -> np.ndarray:
        values = {**self.params, **self.controls}
        return np.array([values[n] for n in model.param_names], float)


class OrbitSolver:
    """Builds shooting problems for a gait and solves them from seeds or neighbours."""

    def __init__(self, cm: CompiledModel, gait: str, step: float = DEFAULT_STEP,
                 segments: float = DEFAULT_SEGMENTS, method: str = "dop853",
                 free_params: tuple[str, ...] = (), pattern: HybridPattern | None = None,
                 accuracy: float = DEFAULT_ACCURACY):
        if not (step > 0 and np.isfinite(step)):
            raise ModelError(f"step must be positive and finite, got {step}")
        if not (accuracy > 0 and np.isfinite(accuracy)):
            raise ModelError(f"tolerance must be positive and finite, got {accuracy}")
        self.cm = cm
        self.accuracy = accuracy
        self.mesh_options = {"step": step, "accuracy": accuracy}   # for derived solvers
        self.refine = 1.0          # the mesh step is step / refine (grows to meet accuracy)
        self.model = cm.model
        self.gait = gait
        self.pattern = pattern or gait_pattern(self.model, gait)
        self.step, self.segments, self.method = step, segments, method
        self.free_params = tuple(free_params)
        self._problems: dict = {}
        self._functions: dict = {}
        self._rates: np.ndarray | None = None
        self._jacobians: dict = {}
        self.sim = Simulator(cm, self.pattern)
        self._stride_sim = self.sim          # the seed's stride: with the last mesh's schemes
        self._checkers: dict[tuple, Simulator] = {}    # re-simulation at tight tolerances
        self._guessers: dict = {}                       # per problem: nodes of initial guesses
        self._last_check = None                         # (key, scheduled_stride's result)

    def timescale(self, p: np.ndarray) -> float:
        return self.model.scales(p)["time"]

    def problem(self, disc: Discretisation) -> ShootingProblem:
        key = disc.key()
        if key not in self._problems:
            self._problems[key] = ShootingProblem(self.cm, self.pattern, disc, self.free_params)
        return self._problems[key]

    def _function(self, build, prob: ShootingProblem, fixes: list[str]):
        """build(prob, fixes), once per discretisation and set of fixes."""
        key = (build.__name__, prob.disc.key(), tuple(fixes))
        if key not in self._functions:
            self._functions[key] = build(prob, list(fixes))
        return self._functions[key]

    def residual(self, prob: ShootingProblem, fixes: list[str]):
        """(R, J)(w, p, v)."""
        return self._function(ShootingProblem.residual_function, prob, fixes)

    def point_function(self, prob: ShootingProblem, fixes: list[str]):
        """(R, J, JX, dE)(w, p, v) (ShootingProblem.point_function)."""
        return self._function(ShootingProblem.point_function, prob, fixes)

    def quantity_function(self, prob: ShootingProblem, name: str):
        """(q, dq/dw)(w, p) of a fixable quantity (ShootingProblem.quantity_function)."""
        return self._function(_quantity_function, prob, [name])

    def residual_only(self, prob: ShootingProblem, fixes: list[str]):
        """R(w, p, v)."""
        return self._function(ShootingProblem.residual_only_function, prob, fixes)

    def residual_summary(self, prob: ShootingProblem, fixes: list[str]):
        """(R, summary...)(w, p, v)."""
        return self._function(ShootingProblem.residual_summary_function, prob, fixes)

    def discretisation_for(self, durations, p) -> Discretisation:
        """Steps per phase: h = step * sqrt(l/g), and no more than STABLE_RATE / rho where rho
        is the phase's fastest local rate (spectral radius of df/dx at its start and end, from
        the last stride), so that the explicit scheme stays inside its stability region;
        divided by `refine` where the accuracy asks for a finer mesh (refine < 1, a coarser
        mesh, leaves the stability bound and the implicit step as they are). A stiff phase,
        where that bound would cut the default step (DEFAULT_STEP) by more than STIFF_FACTOR (the
        pantograph's damped foot mode in flight), takes the implicit scheme (L-stable: no
        bound) instead, at IMPLICIT_STEP (scaled as `step` is against DEFAULT_STEP)."""
        ts = self.timescale(p)
        T = np.asarray(durations, float)
        h = np.full(T.size, self.step * ts)
        methods = [self.method] * T.size
        rates = self._rates if self._rates is not None and len(self._rates) == T.size else None
        if rates is not None:
            bound = STABLE_RATE / np.maximum(rates, 1e-12)
            for k in range(T.size):
                if DEFAULT_STEP * ts > STIFF_FACTOR * bound[k]:     # the model's stiffness
                    methods[k] = IMPLICIT_METHOD
                    h[k] = IMPLICIT_STEP / DEFAULT_STEP * self.step * ts
                else:
                    h[k] = min(h[k], bound[k])
        # refine > 1 divides every step; refine < 1 (coarser than the default) widens the
        # explicit steps only, never past their stability bound
        for k in range(T.size):
            if self.refine >= 1:
                h[k] /= self.refine
            elif methods[k] == self.method:
                h[k] = h[k] / self.refine if rates is None else \
                    min(h[k] / self.refine, bound[k])
        segs, steps, first = [], [], [1.0] * T.size
        for k, (Tk, hk) in enumerate(zip(T, h)):
            m = max(1, int(np.ceil(Tk / ts * self.segments)))
            segs.append(m)
            n = max(4, int(np.ceil(Tk / m / hk)))
            if methods[k] != self.method and self._mode_switch(k):
                # a geometric start from rho h = rk.TRANSIENT_RATE before the equal steps
                n, first[k] = self._graded_steps(Tk / m, hk, rk.TRANSIENT_RATE / rates[k], n)
            steps.append(n)
        stiff = any(m != self.method for m in methods)
        return Discretisation(segs, steps, self.method, methods if stiff else None,
                              first if stiff else None)

    @staticmethod
    def _graded_steps(T: float, h: float, h0: float, n: int) -> tuple[int, float]:
        """(steps, first) of a segment of duration T: steps h0 GROWTH^i below the equal step
        hu, then equal steps hu <= h (at least 4); first = h0 / hu (Discretisation). The ramp
        is the shortest one, r steps (summing to h0 (G^r - 1) / (G - 1)), that reaches the
        equal step filling the rest of T: h0 G^r >= hu."""
        G = rk.GROWTH
        hu = n_eq = None
        for r in range(1000):
            ramp = h0 * (G ** r - 1) / (G - 1)
            if ramp >= T:                   # no room for more growing steps
                break
            n_eq = max(4, int(np.ceil((T - ramp) / h)))
            hu = (T - ramp) / n_eq
            if h0 * G ** r >= hu:
                break
        if hu is None or h0 >= hu:
            return n, 1.0
        return n_eq + Discretisation.ramp_steps(h0 / hu), h0 / hu

    def _mode_switch(self, k: int) -> bool:
        """Does phase k start in another mode than the one before it (cyclically; a stride
        that ends with a mirror image compared as it stands)?"""
        legs = self.model.leg_names
        before = self.pattern.phases[k - 1].flags(legs)
        return [list(v) for v in before] != [list(v) for v in self.pattern.phases[k].flags(legs)]

    def _phase_rates(self, stride, p) -> np.ndarray:
        """Spectral radius of the dynamics Jacobian at the start and end of every phase."""
        starts = [stride.start] + [e.state_after for e in stride.events[:-1]]
        ends = [e.state for e in stride.events]
        return np.array([max(self.sim.fastest_rate(k, x, p) for x in (a, b))
                         for k, (a, b) in enumerate(zip(starts, ends))])

    def forget(self, orbit: "Orbit | None" = None) -> None:
        """Start over as a new solver would, the compiled functions kept: the default mesh
        step (refine 1), no Jacobian kept from an earlier solve, the simulators' step sizes
        forgotten, the stiffness rates taken from orbit's event-based stride (when given and
        it completes; else from the next stride that calibrates them). What a computation finds then depends on its own start only, not on
        what the process ran before (the atlas's earlier families, a batch worker's jobs)."""
        self.refine = 1.0
        self._rates = None           # until a stride calibrates them (below, or from_state)
        self._jacobians.clear()      # Newton's start from a neighbouring solve's Jacobian
        for sim in (self.sim, *self._checkers.values(), *self._guessers.values()):
            sim.forget()
        self._stride_sim = self.sim
        self._last_check = None
        if orbit is not None:
            p = orbit.param_vector(self.model)
            try:
                # the checker's stride (as mesh_error's, which it serves next): one calibration
                self.calibrate(self.scheduled_stride(self.problem_of(orbit),
                                                     np.array(orbit.unknowns, float), p)[2], p)
            except SimulationError:
                pass

    def calibrate(self, stride, p: np.ndarray) -> None:
        """Take the phases' stiffness rates (for the mesh's step sizes) from this stride."""
        self._rates = self._phase_rates(stride, p)

    @staticmethod
    def schemes(disc: Discretisation) -> dict:
        """A Simulator's methods and graded phases that follow the mesh's (none: DOP853 on
        equal steps). With SIMULATE_IMPLICIT false the simulator keeps DOP853 on a stiff
        phase too, with the mesh's graded start (measured faster at its 1e-12 tolerance)."""
        if not disc.methods:
            return {}
        P = len(disc.segments)
        methods = tuple(disc.phase_method(k) if SIMULATE_IMPLICIT else "dop853"
                        for k in range(P))
        return {"methods": methods, "graded": tuple(disc.graded(k) for k in range(P))}

    def simulator(self, tol: float, disc: Discretisation) -> Simulator:
        """The event-based checker at tolerance tol with the mesh's schemes, one per kind."""
        sch = self.schemes(disc)
        key = (tol, tuple(sorted(sch.items())))
        if key not in self._checkers:
            self._checkers[key] = Simulator(self.cm, self.pattern, tol=tol, **sch)
        return self._warm(self._checkers[key])

    def _warm(self, sim: Simulator) -> Simulator:
        """sim, given the step sizes of a calibrated simulator of the same schemes and
        tolerance when it has none (the seed's stride and the first mesh check, or forget's
        calibration and a later seed's stride, calibrate once between them)."""
        for other in (self.sim, *self._checkers.values()):
            if sim.adopt(other):
                break
        return sim

    def guess(self, prob: ShootingProblem, stride, p: np.ndarray) -> np.ndarray:
        """The unknowns of `prob` from an event-based stride; its nodes come from timing-based
        integration by a simulator kept per problem (its step sizes calibrate over calls)."""
        key = prob.disc.key()
        if key not in self._guessers:
            self._guessers[key] = Simulator(self.cm, self.pattern, **self.schemes(prob.disc))
        return prob.guess_from_stride(stride, p, self._guessers[key])

    def from_state(self, x0: np.ndarray, p: np.ndarray):
        """Problem and unknowns from an apex state by one event-based stride (a leg in
        stance at the section first gets its foot on the ground: its dependent states are
        solved from the foot constraints)."""
        x0 = self.consistent_start(x0, p)
        try:
            stride = self._warm(self._stride_sim).stride(x0, p)
        except SimulationError as e:
            raise SolveError(f"seed does not complete the {self.pattern.name} pattern: "
                             f"{e}") from None
        T = np.diff([0.0] + [e.time for e in stride.events])
        self.calibrate(stride, p)
        prob = self.problem(self.discretisation_for(T, p))
        # a stiff mesh: later seeds' strides by its schemes too (the explicit one crawls)
        self._stride_sim = self.simulator(1e-12, prob.disc) if prob.disc.methods else self.sim
        return prob, self.guess(prob, stride, p)

    def consistent_start(self, x0: np.ndarray, p: np.ndarray) -> np.ndarray:
        """x0 with the feet of the legs in stance at the section on the ground, at rest."""
        if not self.pattern.section_contact:
            return np.asarray(x0, float)
        P = len(self.pattern.phases)
        prob = self.problem(Discretisation([1] * P, [4] * P, self.method))
        w = np.zeros(prob.nw)
        w[prob.i_u] = np.asarray(p, float)[prob.free_idx]
        z = prob.complete(np.asarray(x0, float)[prob.free_section], w, p)
        return np.array(prob.start_state(z, p), float).ravel()

    def solve(self, w0: np.ndarray, prob: ShootingProblem, p: np.ndarray,
              fixes: dict[str, float], tol: float = 1e-10, max_iter: int = 30) -> Orbit:
        names = list(fixes)
        check_fix_count(prob, self.gait, names)
        F = self.residual(prob, names)
        Fr = self.residual_only(prob, names)
        RS = self.residual_summary(prob, names)
        v = [fixes[n] for n in names]
        jkey = (prob.disc.key(), tuple(names))

        def residual_and_summary(w):
            R, *summary = RS(w, p, v)
            prob.remember_summary(w, p, summary)
            return R

        res = newton(lambda w: F(w, p, v), w0, tol=tol, max_iter=max_iter,
                     names=prob.equation_names(names),
                     feasible=prob.feasible,
                     fun_r=lambda w: Fr(w, p, v), J0=self._jacobians.get(jkey),
                     fun_last=residual_and_summary)
        if res.converged and res.jacobian is not None:
            self._jacobians[jkey] = res.jacobian   # a later neighbouring solve starts from it
        else:
            self._jacobians.pop(jkey, None)        # a failed solve leaves nothing behind
        stats = {"iterations": res.iterations, "jacobian_evaluations": res.jacobians,
                 "residual_history": res.history, "time_s": res.time,
                 "converged": res.converged, "unknowns": prob.nw,
                 "method": "quasi-Newton (exact Jacobian with good Broyden updates, "
                           "refreshed when convergence slows; Armijo backtracking)"}
        if not res.converged:
            raise SolveError(f"solve did not converge: residual {res.residual:.3g} after "
                             f"{res.iterations} iterations ({res.message})", stats)
        w = res.w
        if not prob.feasible(w):
            T = w[prob.i_T] - prob.duration_floor
            k = int(np.argmin(T))
            raise SolveError(f"solve converged to a non-positive duration of phase {k + 1} "
                             f"(ending at {self.pattern.event_names[k]}) after {res.iterations} "
                             f"iterations, residual {res.residual:.3g}: not a valid orbit", stats)
        name, miss = implied_mismatch(prob, w, p)
        if miss > IMPLIED_TOL:
            raise SolveError(f"solve converged after {res.iterations} iterations (residual "
                             f"{res.residual:.3g}) to a point that is not an orbit: {name} at "
                             f"the end differs from its start by {miss:.3g} (its periodicity, "
                             f"implied near an orbit, is not solved for: another root of the "
                             f"energy or foot constraint)", stats)
        bad = prob.violations(w, p)
        if bad:
            what = "; ".join(f"{n} ({val:.3g})" for n, val in bad[:3])
            raise SolveError(f"solve converged after {res.iterations} iterations (residual "
                             f"{res.residual:.3g}) to a physically invalid orbit: {what}", stats)
        depth = prob.swing_depths(w, p)
        if depth:       # feet passing below the ground in swing, allowed for this model's legs
            stats["swing_depth"] = depth
        return self.make_orbit(prob, w, p, names, v, stats)

    def make_orbit(self, prob, w, p_fixed, fix_names, fix_values, stats) -> Orbit:
        m = self.model
        p = prob.full_params(w, p_fixed)
        _, energy, _, periodic, x0 = prob.summary(w, p_fixed)
        times = np.cumsum(w[prob.i_T])
        pd = dict(zip(m.param_names, map(float, p)))
        controls = {n: pd.pop(n) for n in m.control_names}
        return Orbit(
            model=m.name, model_hash=m.hash, gait=self.gait, pattern=self.pattern.name,
            params=pd, controls=controls,
            apex=dict(zip(m.state_names, map(float, x0))),
            events=[{"name": n, "time": float(t)} for n, t in zip(self.pattern.event_names, times)],
            period=float(times[-1]), residual=float(np.max(np.abs(periodic))) if periodic.size
            else 0.0, energy=float(energy[0]), stats=stats, unknowns=[float(a) for a in w],
            discretisation=prob.disc.to_dict(),
            fixes=dict(zip(fix_names, map(float, fix_values))))

    def problem_of(self, orbit: Orbit, source: str = "orbit") -> ShootingProblem:
        """The shooting problem the orbit was solved on; its unknowns must fit it."""
        try:
            prob = self.problem(Discretisation(**orbit.discretisation))
        except (TypeError, ValueError, KeyError) as e:
            raise ModelError(f"{source}: unusable discretisation ({e})") from None
        if len(orbit.unknowns) != prob.nw:
            raise ModelError(f"{source}: {len(orbit.unknowns)} unknowns, but gait {self.gait} "
                             f"of {self.model.name} on its mesh has {prob.nw}")
        return prob

    def check_solution(self, orbit: Orbit, source: str = "orbit", tol: float = 1e-8) -> None:
        """Refuse an orbit whose unknowns do not solve its gait's shooting equations (each
        phase's continuity, guards at the events, periodicity) to tol, in max |R|: a record
        edited, truncated or made with other parameters is not a periodic orbit."""
        prob = self.problem_of(orbit, source)
        w = np.array(orbit.unknowns, float)
        R = np.atleast_1d(np.asarray(self.residual_only(prob, [])(
            w, orbit.param_vector(self.model), np.zeros(0)), float))
        bad = float(np.max(np.abs(R))) if R.size else 0.0
        if not bad <= tol:
            where = prob.equation_names([])[int(np.argmax(np.abs(R)))] if np.all(
                np.isfinite(R)) else "a non-finite residual"
            raise SolveError(f"{source} is not a periodic orbit of {self.model.name} "
                             f"{self.gait}: shooting residual {bad:.3g} > {tol:g} (largest in "
                             f"{where}); solve it again (slipgen solve --seed)")

    def untied(self, prob: ShootingProblem):
        """The untied problem of a tied gait's problem (symmetry.Untied), once per mesh."""
        from .symmetry import Untied

        key = ("untied", prob.disc.key())
        if key not in self._problems:
            self._problems[key] = Untied(prob)
        return self._problems[key]

    def scheduled_stride(self, prob: ShootingProblem, w, p_fixed):
        """(x0, durations, stride): the event-based stride at 1e-12 from the section state of
        w, on the gait's schedule (swing feet land at their scheduled touchdown). The last one
        is kept: the mesh check, re-meshing and forget ask for the same point's (read-only)."""
        w = np.asarray(w, float)
        key = (prob.disc.key(), w.tobytes(), np.asarray(p_fixed, float).tobytes())
        last = self._last_check            # one read: threads may share the solver
        if last is not None and last[0] == key:
            return last[1]
        p = prob.full_params(w, p_fixed)
        x0 = np.asarray(prob.start_state(w[prob.i_z], p), float).ravel()
        sim = self.simulator(1e-12, prob.disc)
        T = w[prob.i_T]
        sim.set_schedule(T)
        out = (x0, T, sim.stride(x0, p))
        self._last_check = (key, out)
        return out

    def mesh_error(self, prob: ShootingProblem, w, p_fixed) -> float:
        """|P_event(z) - P_mesh(z)| / max(1, |z|) on the section: the shooting mesh's error
        against the event-based stride at 1e-12 (P_mesh(z) = z at a solution)."""
        x0, _, stride = self.scheduled_stride(prob, w, p_fixed)
        end = prob.apply_swap(stride.end)
        sec = prob.free_section
        return float(np.max(np.abs(end[sec] - x0[sec])) / max(1.0, np.max(np.abs(x0[sec]))))

    def event_differences(self, prob: ShootingProblem, w, p_fixed) -> str:
        """Where the event-based stride at 1e-12 (on the gait's schedule) leaves the orbit: the
        first event whose time differs from the orbit's by more than 1e-6 of the stride, or
        the simulator's failure ('' if every event agrees)."""
        try:
            _, T, stride = self.scheduled_stride(prob, w, p_fixed)
        except SimulationError as e:
            return f"the event-based stride fails: {e}"
        times = np.cumsum(T)
        early = {"TD": " (a swing foot reaches the ground earlier)",
                 "LO": " (the contact force reaches zero earlier)"}
        for ev, t in zip(stride.events, times):
            if abs(ev.time - t) > 1e-6 * max(1.0, times[-1]):
                return (f"the event-based stride's {ev.name} comes at t = {ev.time:.6g}, the "
                        f"orbit's at {t:.6g}" + (early.get(ev.name.split("_")[0], "")
                                                 if ev.time < t else ""))
        return ""

    def refinement(self, err: float, order: int = 8) -> float:
        """Step division that should bring a mesh error err of the given order (the mesh's
        lowest) below the accuracy (1 where the step is already divided by MAX_REFINE: no
        finer mesh is tried)."""
        f = min(8.0, max(1.5, 1.3 * (err / self.accuracy) ** (1 / order)))
        return float(max(1.0, min(f, MAX_REFINE / self.refine)))

    def accurate(self, orbit: Orbit, fixes: dict[str, float]) -> Orbit:
        """The orbit on a mesh fine enough that it meets the accuracy against its event-based
        re-simulation: the mesh error is measured and, while too large, the step is divided
        (error model of the mesh's order) and the orbit solved again on the finer mesh."""
        p = orbit.param_vector(self.model)
        prob = self.problem_of(orbit)
        w = np.array(orbit.unknowns, float)
        try:
            err = self.mesh_error(prob, w, p)
        except SimulationError as e:
            orbit.stats["mesh_error"] = None
            orbit.stats["mesh_note"] = f"not checked: the event-based stride fails ({e})"
            return orbit
        n, last = 0, np.inf
        if self.accuracy < err <= 1e-4:
            orbit, err = self._polished(orbit, prob, p, fixes, err)
        while err > self.accuracy:
            if err > 1e-4:          # not a mesh error: the event-based stride takes other events
                raise SolveError(f"the event-based re-simulation does not follow this orbit "
                                 f"(difference {err:.3g}): its events differ from the "
                                 f"pattern's", orbit.stats)
            if n == MAX_REFINEMENTS or err > 0.5 * last:
                why = "" if n < MAX_REFINEMENTS else f" after {n} mesh refinements"
                if err > 0.5 * last:
                    why = (f": the error no longer falls with the mesh step after {n} "
                           f"refinements (the event-based re-simulation's own error is "
                           f"reached)")
                raise SolveError(f"orbit does not meet the accuracy {self.accuracy:g} against "
                                 f"its event-based re-simulation{why} (error {err:.3g})",
                                 orbit.stats)
            last = err
            f = self.refinement(err, prob.disc.order)
            if f == 1.0:
                raise SolveError(f"orbit does not meet the accuracy {self.accuracy:g} against "
                                 f"its event-based re-simulation with the mesh step divided by "
                                 f"{MAX_REFINE:g} (error {err:.3g})", orbit.stats)
            self.refine *= f
            n += 1
            x0 = orbit.apex_vector(self.model)
            new_prob, w0 = self.from_state(x0, p)
            stats = orbit.stats
            orbit = self.solve(w0, new_prob, p, fixes)
            orbit.stats.update(iterations_before_refinement=stats.get("iterations", 0) +
                               stats.get("iterations_before_refinement", 0))
            err = self.mesh_error(new_prob, np.array(orbit.unknowns, float), p)
            if self.accuracy < err <= 1e-4:
                orbit, err = self._polished(orbit, new_prob, p, fixes, err)
        orbit.stats.update(mesh_error=err, mesh_refinements=n, accuracy=self.accuracy,
                           step=self.step / self.refine)
        return orbit

    def _polished(self, orbit: Orbit, prob, p, fixes, err: float) -> tuple[Orbit, float]:
        """The orbit solved on the same mesh to a residual near round-off (1e-13), if that
        brings it closer to its event-based re-simulation: on an unstable orbit the solve's
        tolerance (1e-10), carried through the stride, is most of that difference; it is not
        a mesh error, and a finer mesh does not reduce it."""
        try:
            new = self.solve(np.array(orbit.unknowns, float), prob, p, fixes, tol=1e-13,
                             max_iter=4)
            e = self.mesh_error(prob, np.array(new.unknowns, float), p)
        except (SolveError, SimulationError):
            return orbit, err
        return (new, e) if e < err else (orbit, err)

    def resimulate(self, orbit: Orbit, tol: float = 1e-12) -> float:
        """Max abs periodicity residual of the orbit re-simulated event-based at tight tolerance."""
        prob = self.problem_of(orbit)
        x0 = orbit.apex_vector(self.model)
        p = orbit.param_vector(self.model)
        sim = self.simulator(tol, prob.disc)
        sim.set_schedule(np.diff([0.0] + [e["time"] for e in orbit.events]))
        st = sim.stride(x0, p)
        xe = prob.apply_swap(st.end)
        return float(np.max(np.abs(xe[prob.section] - x0[prob.section])))


_SOLVERS: dict = {}


def _quantity_function(prob: ShootingProblem, names: list[str]):
    return prob.quantity_function(names[0])


def implied_mismatch(prob: ShootingProblem, w, p_fixed) -> tuple[str, float]:
    """The section state whose periodicity is implied rather than solved for (the vertical
    coordinate of a conservative model, by the energy; a stance foot's dependent states, by its
    constraint) that misses it most: (name, |S x_end - x0| / max(1, |x0|)). Zero on an orbit;
    not on a solution of the reduced system that is none (the energy's other root: the same
    energy at another height with a stance spring stretched)."""
    rows = [i for i in prob.free_section if i not in prob.periodic_rows]
    if not rows:
        return "", 0.0
    p = prob.full_params(w, p_fixed)
    x0 = np.asarray(prob.start_state(np.asarray(w)[prob.i_z], p), float).ravel()
    end = prob.apply_swap(prob.phase_end_states(w, p_fixed)[-1])
    err = np.abs(end[rows] - x0[rows]) / max(1.0, float(np.max(np.abs(x0[prob.section]))))
    iy = prob.model.q.index(prob.model.vertical)
    # the vertical coordinate first: where it misses, the stance states following it do too
    k = rows.index(iy) if iy in rows and err[rows.index(iy)] > IMPLIED_TOL else \
        int(np.argmax(err))
    return prob.model.state_names[rows[k]], float(err[k])


def check_fix_count(prob: ShootingProblem, gait: str, names: list[str]) -> None:
    """A gait is a one-parameter family per free unknown beyond the shooting equations: it
    takes exactly nw - n_eq_base fixes (the section states, controls and freed parameters
    less the periodicity and foot rows), whatever the mesh."""
    need = prob.nw - prob.n_eq_base
    if len(names) != need:
        raise ModelError(f"gait {gait} needs exactly {need} --fix (got {len(names)}: "
                         f"{', '.join(names) or 'none'}); choose from "
                         f"{', '.join(prob.z_names + prob.free + ['energy'])}")


def coarsest_problem(cm: CompiledModel, pattern: HybridPattern,
                     free_params: tuple[str, ...] = ()) -> ShootingProblem:
    """The pattern's shooting problem on its coarsest mesh (one segment of 4 steps a phase):
    its unknowns' layout and equations, which do not depend on the mesh."""
    P = len(pattern.phases)
    return ShootingProblem(cm, pattern, Discretisation([1] * P, [4] * P), tuple(free_params))


def fix_count_check(cm: CompiledModel, gait: str, names: list[str],
                    free_params: tuple[str, ...] = ()) -> None:
    """check_fix_count before any solve."""
    prob = coarsest_problem(cm, gait_pattern(cm.model, gait), free_params)
    check_fix_count(prob, gait, list(names))


def orbit_solver(cm: CompiledModel, gait: str, **options) -> OrbitSolver:
    """One OrbitSolver per (compiled model, gait, options) and process: the CasADi graphs and
    Jacobians it builds are reused by every later solve. step / accuracy of None are the
    defaults."""
    options = {k: v for k, v in options.items() if v is not None}
    options.setdefault("step", DEFAULT_STEP)
    options.setdefault("accuracy", DEFAULT_ACCURACY)
    key = (cm.key, cm.model.name, gait, tuple(sorted((k, str(v)) for k, v in options.items())))
    if key not in _SOLVERS:
        _SOLVERS[key] = OrbitSolver(cm, gait, **options)
    return _SOLVERS[key]


def seed_document(d: dict, model: Model) -> tuple["Orbit | None", dict, dict]:
    """A --seed file read as (orbit, apex, controls): an orbit file (with unknowns), or any
    document with an apex state, such as `slipgen simulate --json` output (its starting apex,
    parameters and controls) or a hand-made {"apex": {...}, "controls": {...}}."""
    if not isinstance(d, dict):
        raise ModelError(f"seed file is a JSON {type(d).__name__}, not an object")
    if d.get("schema") == SCHEMA and "unknowns" in d:
        orbit = Orbit.from_dict(d, "seed file")
        if orbit.model == model.name:
            orbit.check(model, "seed file")
        return orbit, {}, {}
    if d.get("model") not in (None, model.name):
        raise ModelError(f"seed is of model {d.get('model')}, not {model.name}")
    apex = d.get("apex")
    if not isinstance(apex, dict):
        raise ModelError("seed file has neither shooting unknowns (an orbit file) nor an "
                         "\"apex\" state (simulate --json output, or {\"apex\": {...}, "
                         "\"controls\": {...}})")
    values = {**(d.get("params") or {}), **(d.get("controls") or {})}
    for what, vals in (("apex", apex), ("params/controls", values)):
        for k, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ModelError(f"seed file: {what} value of {k!r} is not a finite number: "
                                 f"{v!r}")
    controls = {k: float(v) for k, v in values.items() if k in model.control_names}
    return None, {k: float(v) for k, v in apex.items()}, controls


def solve_gait(cm: CompiledModel, gait: str, fixes: dict[str, float] | None = None,
               params: dict[str, float] | None = None, seed: Orbit | None = None,
               apex: dict[str, float] | None = None, controls: dict[str, float] | None = None,
               **options) -> Orbit:
    """Solve a gait (shipped, or an event list) from a neighbouring orbit `seed`, from an apex
    state `apex` (simulated once for the event times), or from the gait's declared seed.
    Without fixes: a seed orbit's own fixes; else the gait's declared fix names, at the
    values an apex (or controls) given names and the declared values otherwise; a gait
    without a declared fix holds the apex height."""
    model = cm.model
    solver = orbit_solver(cm, gait, **options)
    solver.refine = 1.0            # each solve starts from the default mesh step
    spec = model.gaits.get(gait)
    if spec is None and not gait.startswith("events:"):
        gait_pattern(model, gait)               # raises: unknown gait
    overrides = dict(params or {})
    if seed is not None:
        base = {**seed.params, **seed.controls}
        p = np.array(model.param_vector({**base, **overrides, **(controls or {})}), float)
        prob = solver.problem_of(seed)
        w0 = np.array(seed.unknowns, float)
        w0[prob.i_u] = p[prob.free_idx]
        # the seed's own fixes (an orbit chosen at y = 1.3 is solved at y = 1.3), else the
        # gait's fix names at the seed's values
        default_fix = dict(seed.fixes) or _fixes_at(
            spec, {**seed.apex, **seed.params, **seed.controls})
    else:
        given = {} if apex is None else {**apex, **(controls or {})}
        if apex is None:
            if spec is None or not spec.get("seed"):
                raise ModelError(f"gait {gait} of model {model.name} has no seed: give --apex, "
                                 f"--seed, or find one with `slipgen seed {model.name} --gait "
                                 f"{gait}`")
            apex = spec["seed"]["apex"]
            controls = {**spec["seed"].get("controls", {}), **(controls or {})}
        p = np.array(model.param_vector({**(controls or {}), **overrides}), float)
        x0 = apex_state(model, apex, p)
        prob, w0 = solver.from_state(x0, p)
        vert = model.role("vertical")
        # the gait's fix names, at the values given with the apex where it names them
        default_fix = _fixes_at(spec, given) or {vert: float(x0[model.state_names.index(vert)])}
    fixes = default_fix if fixes is None else dict(fixes)
    # a fixed value that is also an unknown starts at its target
    for name, val in fixes.items():
        if name in prob.z_names:
            w0[prob.i_z.start + prob.z_names.index(name)] = val
        elif name in prob.free:
            w0[prob.i_u.start + prob.free.index(name)] = val
    return solver.accurate(solver.solve(w0, prob, p, fixes), fixes)


def _fixes_at(spec: dict | None, values: dict[str, float]) -> dict[str, float]:
    """The gait's declared fix (its seed's), each name at values[name] where given."""
    declared = dict(spec["seed"].get("fix", {})) if spec and spec.get("seed") else {}
    return {k: float(values.get(k, v)) for k, v in declared.items()}


def apex_state(model: Model, given: dict[str, float], p: np.ndarray) -> np.ndarray:
    """Full state from named values. Unnamed velocities and the horizontal and vertical
    coordinates are 0; an unnamed coordinate with a spring acting on it directly starts at that
    spring's rest value with thrust off (leg lengths at the rest length, the pantograph's joints
    at their rest angles, any other spring on a coordinate at its rest), others at 0."""
    names = model.state_names
    for k in given:
        if k not in names:
            raise ModelError(f"unknown state {k!r} for model {model.name}; "
                             f"states: {', '.join(names)}")
    rest = dict(rest_values(model, tuple(float(v) for v in p)))
    x = np.zeros(model.nx)
    for i, n in enumerate(names):
        if n in given:
            x[i] = float(given[n])
        elif i < model.nq and i in rest:
            x[i] = rest[i]
    return x


@functools.lru_cache(maxsize=256)
def rest_values(model: Model, p: tuple) -> dict[int, float]:
    """{coordinate index: rest value} (NumericModel.rest_values), cached per parameter tuple."""
    return model.rest_values(p)


def transfer_from_passive(cm: CompiledModel, gait: str, passive: Orbit,
                          hold: tuple[str, ...] | None = None,
                          fixes: dict[str, float] | None = None) -> tuple[Orbit, dict]:
    """Thesis 3.5.1: a non-conservative gait from a passive (extended SLIP) one, in two stages.

    1. The passive apex states shared by name (all but the leg lengths and their rates) are
       held; the remaining unknowns (l, dl, l_thrust, durations, nodes) are fitted by
       Gauss-Newton, the system being overdetermined (nearly periodic).
    2. Everything is freed but the gait's fix (by default the passive apex height), and
       Newton solves the square system.
    """
    model = cm.model
    from .codegen import open_model

    try:
        source = open_model(passive.model)
    except ModelError:
        source = None
    if source is not None and not source.conservative:
        raise ModelError(f"--from-passive: model {passive.model} is not conservative ("
                         f"{'; '.join(source.nonconservative_reasons())}): the transfer needs a "
                         "passive gait whose energy is a first integral")
    solver = orbit_solver(cm, gait)
    spec = model.gaits.get(gait)
    if spec is None:
        raise ModelError(f"unknown gait {gait!r} for model {model.name}")
    p = np.array(model.param_vector(spec["seed"].get("controls", {})), float)
    shared = {k: v for k, v in passive.apex.items() if k in model.state_names}
    lengths = {str(leg.length) for leg in model.legs}
    lengths |= {"d" + n for n in lengths}
    hold = hold or tuple(k for k in shared if k not in lengths
                         and k not in (model.role("forward"), model.role("vertical_rate")))
    x0 = apex_state(model, {k: shared[k] for k in hold}, p)
    prob, w0 = solver.from_state(x0, p)
    held = [h for h in hold if h in prob.z_names]
    F1 = solver.residual(prob, held)
    r1 = newton(lambda w: F1(w, p, [shared[h] for h in held]), w0, tol=1e-12, max_iter=15,
                feasible=prob.feasible)
    stage1 = {"held": held, "residual": r1.residual, "iterations": r1.iterations}
    vert = model.role("vertical")
    fixes = dict(fixes) if fixes else {vert: shared.get(vert, x0[model.state_names.index(vert)])}
    orbit = solver.solve(r1.w, prob, p, fixes)
    return orbit, stage1
