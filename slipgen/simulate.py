"""Strides of the hybrid dynamics: event-based and timing-based, with an energy ledger.

Each phase is integrated by CVODES (CasADi integrator) on the compiled right-hand side over
normalised time tau in [0, 1], t = H tau, with the horizon H a parameter, so one integrator per
mode serves every duration. Event-based: the phase's guard is sampled on a grid per horizon
chunk; the first sign change is refined by safeguarded Newton on the sub-step length,
g(delta) -> 0 with g' = grad g . f. Timing-based (thesis 3.3.3): each phase runs for a given
duration and the guard residuals at the given times are returned.

The state is augmented by the dissipated energy E_d' = d(qd) . qd, so over a stride

    E_end - E_start = thrust input + liftoff switch - touchdown losses - E_d      (ledger)

where E = T + U_g + U_e(s) with the thrust switches s of the current mode.
"""
from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from .codegen import LEG_FIELDS, CompiledModel
from .deadline import check
from .errors import SimulationError
from .hybrid import Event, HybridPattern, Phase

NF = len(LEG_FIELDS)


@dataclasses.dataclass
class EventRecord:
    name: str
    time: float
    state: np.ndarray         # just before the reset
    state_after: np.ndarray   # just after the reset
    energy_before: float
    energy_after: float


@dataclasses.dataclass
class Stride:
    start: np.ndarray
    events: list[EventRecord]
    times: np.ndarray         # samples for plots
    states: np.ndarray        # (len(times), nx)
    modes: list[int]          # phase index of each sample
    energy: dict
    guard_residuals: list[float] | None = None

    @property
    def end(self) -> np.ndarray:
        return self.events[-1].state_after

    @property
    def period(self) -> float:
        return self.events[-1].time


class Simulator:
    """Event- and timing-based strides of one compiled model along a hybrid pattern."""

    def __init__(self, cm: CompiledModel, pattern: HybridPattern, tol: float = 1e-12,
                 samples: int = 16, max_time: float | None = None):
        self.cm = cm
        self.model = cm.model
        self.pattern = pattern
        self.tol = tol
        self.K = samples
        self.max_time = max_time
        self.n = self.model.nq
        self.nx = self.model.nx
        self.np = len(self.model.params)
        self.legs = self.model.leg_names
        self.iy = self.model.q.index(self.model.vertical)
        self._integrators: dict = {}
        self._guards: dict = {}
        self._last_duration: dict[int, float] = {}

    # -- building blocks ------------------------------------------------------------------------
    def _integrator(self, phase: Phase, grid: bool):
        c, s = phase.flags(self.legs)
        key = (tuple(c), tuple(s), grid)
        if key not in self._integrators:
            X = ca.MX.sym("x", self.nx + 1)
            P = ca.MX.sym("p", self.np + 1)
            f = self.cm.mode("dynamics", c)(X[:self.nx], P[:self.np], s)
            pd = self.cm.functions["damping_power"](X[:self.nx], P[:self.np])
            dae = {"x": X, "p": P, "ode": P[self.np] * ca.vertcat(f, pd)}
            tf = list(np.linspace(0, 1, self.K + 1)[1:]) if grid else 1.0
            opts = {"abstol": self.tol, "reltol": self.tol, "max_num_steps": 200000,
                    "linear_multistep_method": "adams", "nonlinear_solver_iteration": "functional"}
            self._integrators[key] = ca.integrator("phase", "cvodes", dae, 0.0, tf, opts)
        return self._integrators[key]

    def guard_expr(self, event: Event, phase: Phase, x, p):
        """Signed guard: positive during the phase, crossing zero downwards at the event."""
        i = self.legs.index(event.legs[0]) if event.legs else None
        if event.kind == "apex":
            return x[self.n + self.iy]
        legs = self.cm.functions["legs"](x, p)
        if event.kind == "touchdown":
            return legs[NF * i + 1]
        if event.kind == "thrust":
            return -legs[NF * i + 5]
        c, s = phase.flags(self.legs)
        return self.cm.mode("contact_force", c)(x, p, s)[2 * i + 1]

    def _guard(self, phase: Phase):
        key = (phase.contact, phase.thrust, phase.end)
        if key not in self._guards:
            x = ca.MX.sym("x", self.nx)
            p = ca.MX.sym("p", self.np)
            g = self.guard_expr(phase.end, phase, x, p)
            c, s = phase.flags(self.legs)
            f = self.cm.mode("dynamics", c)(x, p, s)
            gd = ca.jtimes(g, x, f)
            legs = self.cm.functions["legs"](x, p)
            lengths = ca.vertcat(*[legs[NF * k + 4] for k in range(len(self.legs))])
            G = ca.Function("guard", [x, p], [g, gd, lengths])
            self._guards[key] = (G, G.map(self.K))
        return self._guards[key]

    def _fused(self, phase: Phase):
        """One CasADi call per chunk and per Newton step of event location.

        chunk(x, p, H)   -> states on the grid (nx+1 x K), guard values, leg lengths
        advance(x, p, d) -> state after d, guard, guard rate
        """
        key = ("fused", phase.contact, phase.thrust, phase.end)
        if key not in self._guards:
            G, Gmap = self._guard(phase)
            Fg = self._integrator(phase, grid=True)
            F1 = self._integrator(phase, grid=False)
            x = ca.MX.sym("x", self.nx + 1)
            p = ca.MX.sym("p", self.np)
            H = ca.MX.sym("H")
            Xg = Fg(x0=x, p=ca.vertcat(p, H))["xf"]
            g, _, lens = Gmap(Xg[:self.nx, :], ca.repmat(p, 1, self.K))
            chunk = ca.Function("chunk", [x, p, H], [Xg, g, lens])
            xe = F1(x0=x, p=ca.vertcat(p, H))["xf"]
            ge, gde, _ = G(xe[:self.nx], p)
            advance = ca.Function("advance", [x, p, H], [xe, ge, gde])
            self._guards[key] = (chunk, advance)
        return self._guards[key]

    def reset(self, event: Event, phase_after: Phase, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        if event.kind == "touchdown":
            c, _ = phase_after.flags(self.legs)
            return np.array(self.cm.mode("impact", c)(x, p), float).ravel()
        if event.kind == "liftoff":
            mask = [1.0 if n in event.legs else 0.0 for n in self.legs]
            return self.cm.call("liftoff", x, p, mask)
        return x.copy()

    def energy(self, x: np.ndarray, p: np.ndarray, phase: Phase) -> float:
        _, s = phase.flags(self.legs)
        return float(np.sum(self.cm.call("energy", x, p, s)))

    def _phase_after(self, k: int) -> Phase:
        phases = self.pattern.phases
        return phases[k + 1] if k + 1 < len(phases) else phases[0]

    def _timescale(self, x, p) -> float:
        legs = self.cm.call("legs", x, p)
        L = max(abs(legs[NF * k + 4]) for k in range(len(self.legs))) or 1.0
        g = float(np.asarray(p)[self.model.param_names.index(str(self.model.gravity))]) \
            if str(self.model.gravity) in self.model.param_names else 1.0
        return float(np.sqrt(L / max(g, 1e-12)))

    # -- event-based ------------------------------------------------------------------------------
    def stride(self, x0, p) -> Stride:
        """One pass through the pattern from x0 (an apex state), events located to tolerance."""
        x = np.asarray(x0, dtype=float).copy()
        p = np.asarray(p, dtype=float)
        if x.shape != (self.nx,):
            raise SimulationError(f"state has {x.size} entries, model needs {self.nx}")
        ts = self._timescale(x, p)
        t_max = self.max_time or 400 * ts
        t, ed = 0.0, 0.0
        times, states, modes, records = [0.0], [x.copy()], [0], []
        E_start = self.energy(x, p, self.pattern.phases[0])
        ledger = dict(touchdown_loss=0.0, thrust_input=0.0, liftoff_input=0.0)
        for k, phase in enumerate(self.pattern.phases):
            G, Gmap = self._guard(phase)
            g0 = float(G(x, p)[0])
            # right after an event a guard may start at zero (a massless leg touches down with
            # its spring at rest, so lambda_y = 0): allow round-off there, nowhere else
            if g0 <= 0 and not (k > 0 and g0 > -1e-9 * (1.0 + float(np.max(np.abs(x))))):
                raise SimulationError(self._invalid_start(phase, x, g0))
            chunk_fn, _ = self._fused(phase)
            # horizon: 1.2x this phase's first duration (events then fall on the first chunk)
            chunk = self._last_duration.get(k, 0.5 * ts) * 1.2
            t_phase = 0.0
            while True:
                check()
                if t_phase > t_max:
                    raise SimulationError(f"no {phase.end.name} event within t = {t_max:.3g} "
                                          f"(phase {k + 1} of {self.pattern.name})")
                Xg, gs, lens = (np.array(v) for v in chunk_fn(np.append(x, ed), p, chunk))
                gs = gs.ravel()
                for j, leg in enumerate(self.legs):
                    if leg in phase.contact and np.any(lens[j] <= 0):
                        raise SimulationError(f"leg {leg} fully compressed (length <= 0) "
                                              f"in phase {k + 1}")
                hit = np.flatnonzero(gs <= 0)
                if hit.size:
                    j = int(hit[0])
                    xa = np.append(x, ed) if j == 0 else Xg[:, j - 1]
                    ga = g0 if j == 0 else float(gs[j - 1])
                    h = chunk / self.K
                    for jj in range(j):
                        times.append(t + t_phase + (jj + 1) * h)
                        states.append(Xg[:self.nx, jj])
                        modes.append(k)
                    delta, xe = self._locate(phase, xa, p, ga, float(gs[j]), h)
                    t_phase += j * h + delta
                    break
                for jj in range(self.K):
                    times.append(t + t_phase + (jj + 1) * chunk / self.K)
                    states.append(Xg[:self.nx, jj])
                    modes.append(k)
                x, ed = Xg[:self.nx, -1].copy(), float(Xg[self.nx, -1])
                g0 = float(gs[-1])
                t_phase += chunk
                chunk = min(2 * chunk, 4 * ts)
            # the first stride sets each phase's horizon for good: later strides (finite
            # differences) then integrate on the same grids, keeping the stride map smooth
            self._last_duration.setdefault(k, t_phase)
            t += t_phase
            x_ev, ed = xe[:self.nx], float(xe[self.nx])
            after = self._phase_after(k)
            x_new = self.reset(phase.end, after, x_ev, p)
            Eb, Ea = self.energy(x_ev, p, phase), self.energy(x_new, p, after if k + 1 < len(
                self.pattern.phases) else self.pattern.phases[0])
            kind = phase.end.kind
            if kind == "touchdown":
                ledger["touchdown_loss"] += Eb - Ea
            elif kind == "thrust":
                ledger["thrust_input"] += Ea - Eb
            elif kind == "liftoff":
                ledger["liftoff_input"] += Ea - Eb
            records.append(EventRecord(self.pattern.event_names[k], t, x_ev.copy(), x_new.copy(),
                                       Eb, Ea))
            times.append(t)
            states.append(x_ev.copy())
            modes.append(k)
            x = x_new
            g0 = 0.0
        E_end = self.energy(x, p, self.pattern.phases[0])
        ledger.update(start=E_start, end=E_end, dissipated=ed)
        ledger["balance_residual"] = (E_end - E_start) - (
            ledger["thrust_input"] + ledger["liftoff_input"] - ledger["touchdown_loss"] - ed)
        return Stride(np.asarray(x0, float), records, np.array(times), np.array(states), modes,
                      ledger)

    def _locate(self, phase, xa, p, ga, gb, h):
        """Find delta in (0, h] with g(x(delta)) = 0, g(0) = ga > 0 >= gb = g(h).

        Newton on delta with g' = grad g . f, kept inside the shrinking bracket (secant or
        bisection when a Newton step leaves it)."""
        _, advance = self._fused(phase)
        lo, hi = 0.0, h
        glo, ghi = ga, gb
        delta = h * ga / (ga - gb) if ga != gb else h
        gtol = 1e-13 * max(1.0, abs(ga), abs(gb))
        xe = None
        for _ in range(60):
            out = advance(xa, p, delta)
            xe = np.array(out[0]).ravel()
            g, gd = float(out[1]), float(out[2])
            if g > 0:
                lo, glo = delta, g
            else:
                hi, ghi = delta, g
            if abs(g) <= gtol or hi - lo < 1e-15 * max(1.0, h):
                break
            step = delta - g / gd if gd != 0 else None
            if step is None or not (lo < step < hi):
                step = lo - glo * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
                if not (lo < step < hi):
                    step = 0.5 * (lo + hi)
            if abs(step - delta) < 1e-16 * max(1.0, h):
                break
            delta = step
        return delta, xe

    def _invalid_start(self, phase: Phase, x, g0) -> str:
        ev = phase.end
        names = self.model.state_names
        if ev.kind == "touchdown":
            return f"invalid start: foot of leg {ev.legs[0]} is not above the ground " \
                   f"(height {g0:.3g})"
        if ev.kind == "apex":
            return f"invalid phase start: body not rising before apex ({names[self.n + self.iy]}" \
                   f" = {x[self.n + self.iy]:.3g})"
        if ev.kind == "liftoff":
            return f"invalid phase: no positive contact force on leg {ev.legs[0]} ({g0:.3g})"
        return f"invalid phase: leg {ev.legs[0]} not compressing (rate {-g0:.3g})"

    # -- timing-based ---------------------------------------------------------------------------
    def timed(self, x0, p, durations) -> Stride:
        """Integrate each phase for the given duration; report guard residuals at those times."""
        x = np.asarray(x0, float).copy()
        p = np.asarray(p, float)
        if len(durations) != len(self.pattern.phases):
            raise SimulationError(f"{len(durations)} durations for "
                                  f"{len(self.pattern.phases)} phases")
        t, ed, records, residuals = 0.0, 0.0, [], []
        for k, (phase, T) in enumerate(zip(self.pattern.phases, durations)):
            if T < 0:
                raise SimulationError(f"negative duration {T} for phase {k + 1}")
            F1 = self._integrator(phase, grid=False)
            xe = np.array(F1(x0=np.append(x, ed), p=np.append(p, T))["xf"]).ravel()
            x_ev, ed = xe[:self.nx], float(xe[self.nx])
            G, _ = self._guard(phase)
            residuals.append(float(np.asarray(G(x_ev, p)[0]).ravel()[0]))
            t += T
            after = self._phase_after(k)
            x_new = self.reset(phase.end, after, x_ev, p)
            records.append(EventRecord(self.pattern.event_names[k], t, x_ev, x_new,
                                       self.energy(x_ev, p, phase),
                                       self.energy(x_new, p, after)))
            x = x_new
        st = Stride(np.asarray(x0, float), records, np.array([0.0]), x[None, :], [0],
                    {"dissipated": ed}, residuals)
        return st


def mirrored(pattern: HybridPattern) -> HybridPattern:
    """The same pattern with legs R and L exchanged (second half of a symmetric stride)."""
    swap = {"R": "L", "L": "R"}
    tokens = []
    for ev in pattern.events:
        if ev.kind == "apex":
            tokens.append("Apex")
        else:
            legs = "".join(swap.get(l, l) for l in ev.legs)
            tokens.append(ev.name.split("_")[0] + "_" + legs)
    return HybridPattern.from_events(pattern.model, pattern.name + "_mirrored", tokens,
                                     pattern.symmetry)


def simulate_strides(cm: CompiledModel, pattern: HybridPattern, x0, p, strides: int = 1,
                     tol: float = 1e-12) -> list[Stride]:
    """N full strides; a half-stride ('swap') pattern is followed by its mirror image."""
    seq = [Simulator(cm, pattern, tol)]
    if pattern.symmetry == "swap":
        seq.append(Simulator(cm, mirrored(pattern), tol))
    out, x = [], np.asarray(x0, float)
    for _ in range(strides):
        for sim in seq:
            st = sim.stride(x, p)
            out.append(st)
            x = st.end
    return out
