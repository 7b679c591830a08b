"""Strides of the hybrid dynamics: event-based and timing-based, with an energy ledger.

Each phase is integrated by compiled Dormand-Prince 8(5,3) steps (flow.py; or Radau IIA, where
the Simulator is given that scheme for a stiff phase) on the augmented state z = (x, E_d),
E_d' = d(qd) . qd the dissipated energy. Event-based: steps of size h_k are
taken in chunks; the phase's guard is evaluated at every node, and the step in which it first
changes sign is cut at the event by Newton on the step length (g(Phi_d(z)) = 0, g' = grad g . F).
The step of each phase is set by the DOP853 error estimate on the first stride (h <- h
min(10, 0.9 err^(-1/8)) per accepted step, as in Hairer & Wanner's controller, one step a call
until h reaches the bound 0.9 h err^(-1/8) its errors above 1e-3 of the tolerance set, then in
chunks; a phase that ends before its errors reach 1e-3 of the tolerance keeps the step that
would bring them there) and then kept, only shrinking when a chunk fails the tolerance: later strides (finite
differences, Newton on the stride map) integrate on the same grid, so the stride map stays
smooth. Chunks hold the steps a phase should take: its duration over its step when the stride
is told its durations (Simulator.expect), else the steps of the last stride, then doubling. A phase marked
graded (a stiff mode after a mode switch) spends its fast transient, rho t < TRANSIENT_SPAN,
in single steps min(h0 GROWTH^i, h_k) from h0 = rk.TRANSIENT_RATE / rho (rho the spectral
radius of df/dx at its start on the first stride; kept, like h_k), with DOP853 at most
EXPLICIT_RAMP / rho (inside its stability region). Their error estimates do not reject them
(they measure local errors in a mode decaying at rate rho, which the flow damps; the test
suite checks the stride's end against the equal-step one at the same tolerance). Timing-based
(thesis 3.3.3): each phase runs for a given duration in equal steps, and the guard residuals at
the given times are returned.

Over a stride

    E_end - E_start = thrust input + liftoff switch - touchdown losses - E_d      (ledger)

where E = T + U_g + U_e(s) with the thrust switches s of the current mode.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import threading

import numpy as np

from . import rk
from .codegen import CompiledModel, mode_bits
from .deadline import check
from .errors import SimulationError
from .flow import CHUNKS, PhaseFlow, build_flows
from .hybrid import MIN_SWING_FRACTION, Event, HybridPattern, Phase
from .modelinfo import leg_index

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0       # step-size controller (Hairer & Wanner)
MAX_PHASE_STEPS = 200_000      # a phase needing more is refused, not crawled through
DIP_SAMPLES = 8                # interior samples of a step whose guard may hide a crossing
TRANSIENT_SPAN = 40.0          # a graded phase's transient lasts rho t < this (e^-40 ~ 4e-18)
CALIBRATION_ERROR = 1e-3       # error norms above it follow the h^(1/expo) model (calibration)
EXPLICIT_RAMP = 1.0            # rho h of the transient's largest explicit step (DOP853 stable)


def _transient_span(h0: float) -> float:
    """The time a graded phase's transient lasts, from its first step h0 = TRANSIENT_RATE/rho."""
    return TRANSIENT_SPAN * h0 / rk.TRANSIENT_RATE if h0 > 0 else 0.0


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
    times: np.ndarray         # samples for plots: the integration nodes and the events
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
    """Event- and timing-based strides of one compiled model along a hybrid pattern.

    tol: relative and absolute tolerance of the error estimate per step;
    max_step: an upper bound on the step (denser samples for plots), in model time units;
    methods: the scheme per phase (default DOP853; radau5 for a stiff phase), graded: per phase
    whether it starts with the geometric steps (the module docstring)."""

    def __init__(self, cm: CompiledModel, pattern: HybridPattern, tol: float = 1e-12,
                 max_step: float | None = None, max_time: float | None = None,
                 methods=None, graded=None):
        if not tol > 0:
            raise SimulationError(f"tolerance must be positive, got {tol}")
        self.cm = cm
        self.model = cm.model
        self.pattern = pattern
        self.tol = tol
        self.max_step = max_step
        self.max_time = max_time
        self.n = self.model.nq
        self.nx = self.model.nx
        self.np = len(self.model.params)
        self.legs = self.model.leg_names
        self.iy = self.model.q.index(self.model.vertical)
        P = len(pattern.phases)
        self.methods = list(methods) if methods else ["dop853"] * P
        self.graded = list(graded) if graded else [False] * P
        self._h: dict[int, float] = {}        # step per phase, set on the first stride
        self._h0: dict[int, float] = {}       # first step of a graded phase, likewise
        self._steps: dict[int, int] = {}      # steps to the event on the last stride
        self._ts: float | None = None         # time scale sqrt(l / g), from the first stride
        self._event_names = pattern.event_names
        self._local = threading.local()
        # touchdowns of legs whose swing may pass below the ground: only a crossing from above
        # counts, after the phase's minimum time (set_schedule). A phase that may vanish (the
        # later leg of a split event) keeps the strict rule: a start past its guard is a wrong
        # event order, refused (symmetry.UntiedStrideMap relies on it)
        # An apex in stance likewise: the body may first fall to its lowest point (dy crossing
        # zero from below) before it rises to the apex.
        self.through = [k not in pattern.may_vanish and (
            (ph.end.kind == "touchdown" and
             all(self.model.swings_through_ground(l) for l in ph.end.legs)) or
            (ph.end.kind == "apex" and bool(ph.contact)))
            for k, ph in enumerate(pattern.phases)]
        self.min_time = [0.0] * len(pattern.phases)
        self._durations: list[float] | None = None     # the next stride's (expect)

    def set_schedule(self, durations, fraction: float = MIN_SWING_FRACTION) -> None:
        """Follow a gait's schedule: a touchdown of a leg swinging through the ground counts
        only after `fraction` of its phase's scheduled duration (the minimum swing time), so a
        dip of the swing foot below the ground earlier in the phase is passed over."""
        self.min_time = [fraction * float(T) if th and ph.end.kind == "touchdown" else 0.0
                         for T, th, ph in zip(durations, self.through, self.pattern.phases)]
        self.expect(durations)

    def expect(self, durations) -> None:
        """The phase durations the next stride should take (a hint that sizes its chunks
        only; it does not change the stride)."""
        self._durations = [float(T) for T in durations]

    def _expected_steps(self, k: int, h: float) -> int:
        """The steps phase k should take to its event: its expected duration over its step
        (a phase with a calibrated explicit step, in a stride given its durations by expect
        or set_schedule), else the steps it took on the last stride (8 on the first). Chunks
        are sized to it."""
        if self._durations is not None and k in self._h and not self.graded[k] and \
                not rk.is_implicit(self.methods[k]):
            return max(1, math.ceil(self._durations[k] / h))
        return self._steps.get(k, 8)

    @property
    def flows(self) -> list[PhaseFlow]:
        """The compiled phase flows on this thread's workspace (buffers are per thread: Dask
        workers may run several jobs of one process, sharing this simulator, at once)."""
        flows = getattr(self._local, "flows", None)
        if flows is None:
            flows = self._local.flows = build_flows(self.cm, self.pattern,
                                                    methods=self.methods)
        return flows

    def _timescale(self, x, p) -> float:
        legs = self.cm.call("legs", x, p)
        lengths = [float(legs[leg_index(k, "length")]) for k in range(len(self.legs))]
        short = [(n, l) for n, l in zip(self.legs, lengths) if not l > 0]
        if short:         # a state no stride can start from (a leg at zero length)
            e = SimulationError(f"invalid start: leg {short[0][0]} has length "
                                f"{short[0][1]:.3g} (give its coordinates a posture with a "
                                "positive leg length)")
            e.at_start = True
            raise e
        return self.model.scales(p, length=max(lengths))["time"]

    def _check_inputs(self, x0, p):
        x = np.asarray(x0, dtype=float)
        p = np.asarray(p, dtype=float)
        if x.shape != (self.nx,):
            raise SimulationError(f"state has {x.size} entries, model needs {self.nx}")
        if p.shape != (self.np,):
            raise SimulationError(f"parameter vector has {p.size} entries, model needs "
                                  f"{self.np}")
        if not (np.isfinite(x).all() and np.isfinite(p).all()):
            e = SimulationError("state or parameters are not finite")
            e.at_start = True
            raise e
        return x, p

    def _initial_step(self, k: int, ts: float) -> float:
        h = self._h.get(k, 0.01 * ts)
        return min(h, self.max_step) if self.max_step else h

    def _first_step(self, k: int, x, p) -> float:
        """The first step of a graded phase starting at x (rk.TRANSIENT_RATE / rho, set on
        the first stride and kept); 0 for a phase that is not graded."""
        if not self.graded[k]:
            return 0.0
        if k not in self._h0:
            self._h0[k] = rk.TRANSIENT_RATE / max(self.fastest_rate(k, x, p), 1e-300)
        return self._h0[k]

    def fastest_rate(self, k: int, x, p) -> float:
        """rho: the spectral radius of df/dx of phase k's mode at state x (its fastest local
        rate, in 1 / time)."""
        c, s = self.pattern.phases[k].flags(self.legs)
        J = np.asarray(self.cm.numeric(f"dfdx_{mode_bits(c)}")(x, p, s), float)
        return float(np.max(np.abs(np.linalg.eigvals(J))))

    def _ramp(self, k: int, h0: float, h: float, T: float) -> list[float]:
        """The first steps of a graded phase, min(h0 GROWTH^i, h), over its transient (at
        most half of T; an explicit scheme's at most EXPLICIT_RAMP / rho)."""
        out, t = [], 0.0
        span = min(_transient_span(h0), 0.5 * T)
        if not rk.is_implicit(self.methods[k]):
            h = min(h, h0 * EXPLICIT_RAMP / rk.TRANSIENT_RATE)
        while t < span:
            out.append(min(h0, h))
            t += out[-1]
            h0 *= rk.GROWTH
        return out

    def adopt(self, other: "Simulator") -> bool:
        """Take other's step sizes, step counts and time scale when this simulator has none
        and other, of the same model, pattern, schemes and tolerance, has calibrated them: its
        first stride then starts from them instead of calibrating again. Whether it did."""
        same = (other.cm is self.cm and other.pattern is self.pattern and
                other.tol == self.tol and other.max_step == self.max_step and
                other.max_time == self.max_time and other.methods == self.methods and
                other.graded == self.graded)
        if self._h or not other._h or other is self or not same:
            return False
        self._h, self._h0, self._steps = dict(other._h), dict(other._h0), dict(other._steps)
        self._ts = other._ts
        return True

    def forget(self) -> None:
        """Drop the step sizes, step counts and time scale learned on earlier strides: the
        next stride calibrates afresh, as in a new process."""
        self._h, self._h0, self._steps, self._ts = {}, {}, {}, None

    # -- event-based ------------------------------------------------------------------------------
    def stride(self, x0, p) -> Stride:
        """One pass through the pattern from x0 (an apex state), events located to tolerance.
        A stride that fails leaves the step sizes as they were before it (a step shrunk on a
        bad state must not slow every later stride)."""
        h_before, steps_before, h0_before = dict(self._h), dict(self._steps), dict(self._h0)
        try:
            return self._stride(x0, p)
        except BaseException:
            self._h, self._steps, self._h0 = h_before, steps_before, h0_before
            raise
        finally:
            self._durations = None

    def _stride(self, x0, p) -> Stride:
        x, p = self._check_inputs(x0, p)
        flows = self.flows
        flows[0].ws.p[:] = p
        if self._ts is None:
            self._ts = self._timescale(x, p)
        ts = self._ts
        t_max = self.max_time or 400 * ts
        tol = self.tol
        z = np.append(x, 0.0)
        t = 0.0
        times, blocks, modes, records = [np.zeros(1)], [x[None, :]], [0], []
        ledger = dict(touchdown_loss=0.0, thrust_input=0.0, liftoff_input=0.0)
        E_start = None
        for k, phase in enumerate(self.pattern.phases):
            fl = flows[k]
            calibrating = k not in self._h
            h = self._initial_step(k, ts)
            hr = self._first_step(k, z[:self.nx], p)      # 0: no growing first steps
            span, last = _transient_span(hr), 0.0
            cap = np.inf if rk.is_implicit(self.methods[k]) else \
                hr * EXPLICIT_RAMP / rk.TRANSIENT_RATE
            expo = fl.spec.error_exponent
            expected = self._expected_steps(k, h)
            t_phase, taken, first = 0.0, 0, True
            bound = np.inf          # calibration: the largest step every chunk would accept
            while True:
                check()
                if t_phase > t_max:
                    raise SimulationError(f"no {phase.end.name} event within t = {t_max:.3g} "
                                          f"(phase {k + 1} of {self.pattern.name})")
                if taken > MAX_PHASE_STEPS:
                    raise SimulationError(f"no {phase.end.name} event within {MAX_PHASE_STEPS} "
                                          f"steps (phase {k + 1} of {self.pattern.name}, "
                                          f"t = {t + t_phase:.6g}, step {h:.3g})")
                ramping = t_phase < span          # the transient: growing steps, one a call
                if calibrating and not ramping and h < last:
                    h, last = last, 0.0           # past it: calibrate on from its last step
                hs = min(hr, h, cap) if ramping else h
                # calibrating, one step a call while the step still grows (below the bound
                # its errors set); at the bound, chunks as on a calibrated stride
                K = 1 if ramping else _chunk_size(
                    expected - taken + 1 if self.through[k] or (calibrating and
                                                                not h >= bound) else
                    max(expected - taken + 1, taken - expected))
                Z, G, Gd, (j, e, lmin, E0, e_all) = fl.chunk(K, z, hs, tol)
                if first:
                    if not self.through[k]:
                        self._check_phase_start(k, phase, z, G[0], t)
                    if k == 0:
                        E_start = E0
                    first = False
                j = int(j)                  # steps before the one crossing the guard (K: none)
                if self.through[k]:
                    j, e = _crossing_from_above(G, K, t_phase, hs, self.min_time[k]), e_all
                if ramping and e < np.inf:
                    e = min(e, 1.0)     # the transient's local errors: the flow damps them
                dip = None
                if e <= 1.0:
                    j, dip = self._dip_crossing(fl, Z, z, G, Gd, j, K, t_phase, hs,
                                                self.min_time[k] if self.through[k] else 0.0)
                if not e <= 1.0:
                    h = hs * (MIN_FACTOR if not e < np.inf else
                              max(MIN_FACTOR, SAFETY * e ** -expo))
                    self._h[k] = min(self._h.get(k, h), h)
                    if h < 1e-14 * ts:
                        raise SimulationError(f"step size underflow in phase {k + 1} of "
                                              f"{self.pattern.name} (error {e:.3g})")
                    continue
                if lmin <= 0:
                    raise SimulationError(f"leg fully compressed (length <= 0) in phase {k + 1}"
                                          f" of {self.pattern.name}")
                if calibrating and e > CALIBRATION_ERROR and not ramping:
                    # the h^(1/expo) error model holds near the tolerance (far below it the
                    # estimate sits on round-off): the step this chunk would accept
                    bound = min(bound, h * SAFETY * e ** -expo)
                if j:
                    blocks.append(Z[:j, :self.nx].copy())
                    times.append(t + t_phase + hs * np.arange(1, j + 1))
                    modes.extend([k] * j)
                if j < K:
                    za = z if j == 0 else Z[j - 1].copy()
                    gb, gpb, hb = (float(G[j + 1]), float(Gd[j + 1]), hs) if dip is None else dip
                    d, ze, Eb, Ea, zr = self._locate(fl, za, float(G[j]), float(Gd[j]),
                                                     gb, gpb, hb)
                    t_phase += j * hs + d
                    taken += j
                    break
                z = Z[-1].copy()
                t_phase += K * hs
                taken += K
                if ramping:
                    hr, last = hr * rk.GROWTH, hs
                elif calibrating:
                    h = min(h * MAX_FACTOR, bound, self.max_step or np.inf)
            if calibrating:
                if bound == np.inf and not ramping and not rk.is_implicit(self.methods[k]):
                    # a phase that ended while its steps still grew, every error estimate
                    # far below the tolerance (its length, not the accuracy, bounded them),
                    # keeps the step that brings its last chunk's error to CALIBRATION_ERROR
                    # of the tolerance, up to the phase's length
                    h = min(h * (MAX_FACTOR if not e > 0 else
                                 min(MAX_FACTOR, SAFETY * (e / CALIBRATION_ERROR) ** -expo)),
                            max(h, t_phase), self.max_step or np.inf)
                self._h[k] = min(h, bound)
            self._steps[k] = taken
            t += t_phase
            x_ev = ze[:self.nx].copy()
            kind = phase.end.kind
            if kind == "touchdown":
                ledger["touchdown_loss"] += Eb - Ea
            elif kind == "thrust":
                ledger["thrust_input"] += Ea - Eb
            elif kind == "liftoff":
                ledger["liftoff_input"] += Ea - Eb
            records.append(EventRecord(self._event_names[k], t, x_ev, zr[:self.nx].copy(),
                                       Eb, Ea))
            times.append(np.array([t]))
            blocks.append(x_ev[None, :])
            modes.append(k)
            z = zr.copy()
        ed = float(z[self.nx])
        E_end = records[-1].energy_after
        ledger.update(start=E_start, end=E_end, dissipated=ed)
        ledger["balance_residual"] = (E_end - E_start) - (
            ledger["thrust_input"] + ledger["liftoff_input"] - ledger["touchdown_loss"] - ed)
        return Stride(x.copy(), records, np.concatenate(times), np.concatenate(blocks), modes,
                      ledger)

    def _check_phase_start(self, k, phase, z, g0, t):
        # right after an event a guard may start at zero (a massless leg touches down with
        # its spring at rest, so lambda_y = 0): allow round-off there, nowhere else
        if g0 <= 0 and not (k > 0 and g0 > -1e-9 * (1.0 + float(np.max(np.abs(z))))):
            what = self._invalid_start(phase, z[:self.nx], g0)
            if k == 0:
                e = SimulationError(f"invalid start: {what}")
                e.at_start = True           # the given state itself, not a later phase
                raise e
            raise SimulationError(f"phase {k + 1} of {self.pattern.name} (ending at "
                                  f"{self._event_names[k]}) cannot start at t = {t:.6g} after "
                                  f"{self._event_names[k - 1]}: {what}")

    @staticmethod
    def _dip_crossing(fl: PhaseFlow, Z, z, G, Gd, j: int, K: int, t0: float, h: float,
                      t_min: float):
        """(j, dip): the first step, up to the one crossing the guard (j), holding a crossing
        from above that its end values hide: both ends positive with the guard dipping below
        zero and back inside, or, in the crossing step itself, an earlier root pair before the
        one its end values bracket (two more roots inside one step). dip = (g, g', d) at a
        point d of that step with g <= 0 and the guard positive before it, so (0, d] brackets
        the first crossing; (j, None) when no step hides one.

        A step is searched where the guard could reach zero inside it by its end slopes
        (min(g_a, |g_b|) < (|g'_a| + |g'_b|) h) and is not monotone as they say (g' changes
        sign, the secant's sign is not the end slopes', or the end slopes are steeper than
        twice the secant; a zero end slope, as at an apex, takes the other's sign): the guard
        is sampled at DIP_SAMPLES interior points, and a dip narrower than that (g' < 0 < g'
        end to end) has its minimum found by Illinois false position on g' from the cubic
        Hermite interpolant's minimum (the interpolant alone errs by O(h^4), more than a
        grazing dip's depth)."""
        n = min(j, K - 1) + 1
        reach = 2.0 * h * float(np.abs(Gd[:n + 1]).max())   # >= (|g'_a| + |g'_b|) h
        g_, gd_ = G[:n + 1].tolist(), Gd[:n + 1].tolist()   # (floats: a chunk is short)
        near = [i for i in range(n) if g_[i] < reach or abs(g_[i + 1]) < reach]
        for i in near:
            ga, gb, gpa, gpb = g_[i], g_[i + 1], gd_[i], gd_[i + 1]
            if not ga > 0 or t0 + (i + 1) * h < t_min:
                continue
            end = h if gb > 0 else _hermite_root(ga, gpa, gb, gpb, h)
            if i == j and not end < h:
                continue
            slope = abs(gpa) + abs(gpb)
            rise = gb - ga
            if min(ga, abs(gb)) >= slope * h or (gpa * rise >= 0 and gpb * rise >= 0
                                                  and 0.25 * slope * h <= abs(rise)):
                continue                # far from zero, or monotone as its end slopes and
                                        # its secant say (a zero slope: an apex)
            za = z if i == 0 else Z[i - 1]
            for k in range(1, DIP_SAMPLES):
                d = k * h / DIP_SAMPLES
                if d >= (end if i == j else h):
                    break
                _, _, (_, g, gd, _, _) = fl.event(za, d, h, newton=False)
                if g <= 0 and t0 + i * h + d >= t_min:
                    return i, (float(g), float(gd), float(d))
            if i == j or not (gb > 0 and gpa < 0 < gpb):
                continue
            lo, hi, flo, fhi = 0.0, h, gpa, gpb
            d = _hermite_minimum(ga, gpa, gb, gpb, h) * h
            side = 0
            for _ in range(40):
                _, _, (_, g, gd, _, _) = fl.event(za, d, h, newton=False)
                if g <= 0:
                    return i, (float(g), float(gd), float(d))
                if gd < 0:
                    lo, flo = d, gd
                    if side == -1:
                        fhi *= 0.5
                    side = -1
                else:
                    hi, fhi = d, gd
                    if side == 1:
                        flo *= 0.5
                    side = 1
                if hi - lo <= 1e-13 * max(1.0, h) or gd == 0:
                    break
                d = lo - flo * (hi - lo) / (fhi - flo)
        return j, None

    def _locate(self, fl: PhaseFlow, za, ga: float, gpa: float, gb: float, gpb: float,
                h: float):
        """The event inside one step: d in (0, h] with g(Phi_d(za)) = 0, ga = g(za) > 0 >= gb.

        Compiled Newton from the root of the cubic Hermite interpolant of (g, g') at the step's
        ends; if it has not converged, Newton kept inside the shrinking bracket (secant or
        bisection when a Newton step leaves it)."""
        gtol = 1e-13 * max(1.0, abs(ga), abs(gb))
        d0 = _hermite_root(ga, gpa, gb, gpb, h)
        ze, zr, (d, g, gd, Eb, Ea) = fl.event(za, d0, h)
        if abs(g) <= gtol and 0.0 < d <= h:
            return d, ze.copy(), Eb, Ea, zr.copy()
        lo, hi, glo, ghi = 0.0, h, ga, gb
        delta = d0
        for _ in range(60):
            ze, zr, (d, g, gd, Eb, Ea) = fl.event(za, delta, h, newton=False)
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
        return delta, ze.copy(), Eb, Ea, zr.copy()

    def _invalid_start(self, phase: Phase, x, g0) -> str:
        ev = phase.end
        names = self.model.state_names
        which = f"leg {ev.legs[0]}" if len(self.legs) > 1 and ev.legs else "the leg"
        if ev.kind == "touchdown":
            return f"the foot of {which} is not above the ground (height {g0:.3g})"
        if ev.kind == "apex":
            return f"body not rising before apex ({names[self.n + self.iy]}" \
                   f" = {x[self.n + self.iy]:.3g})"
        if ev.kind == "liftoff":
            return f"no positive contact force on {which} ({g0:.3g})"
        return f"{which} is not compressing (rate {-g0:.3g})"

    # -- timing-based ---------------------------------------------------------------------------
    def integrate(self, k: int, z, p, T: float, start: bool = True):
        """Phase k's flow for time T from the augmented state z = (x, E_d), in equal steps
        meeting the tolerance (after the growing first steps of a graded phase, when z is the
        phase's start): (z(T), g(z(T)))."""
        fl = self.flows[k]
        fl.ws.p[:] = p
        if T == 0:
            return np.array(z, float), float(fl.chunk(1, z, 0.0, self.tol)[1][0])
        h0 = self._h.get(k) or T / 8
        if self.max_step:
            h0 = min(h0, self.max_step)
        first = self._first_step(k, np.asarray(z)[:self.nx], p) if start else 0.0
        n = max(1, math.ceil(T / h0 - 1e-9))
        for _ in range(40):
            check()
            if n > MAX_PHASE_STEPS:
                break
            ramp = self._ramp(k, first, T / n, T)
            T_rest = T - sum(ramp)
            m = max(1, math.ceil(T_rest / (T / n) - 1e-9))
            zc, h, worst, g = np.array(z, float), T_rest / m, 0.0, None
            for hr in ramp:
                Z, G, _, info = fl.chunk(1, zc, hr, self.tol)
                worst = max(worst, min(info[4], 1.0) if info[4] < np.inf else np.inf)
                zc = Z[-1].copy()
            left = m
            while left:
                K = max(c for c in CHUNKS if c <= left)
                Z, G, _, info = fl.chunk(K, zc, h, self.tol)
                worst = max(worst, info[4])
                zc, g = Z[-1].copy(), float(G[-1])
                left -= K
            if worst <= 1.0:
                return zc, g
            if not worst < np.inf:
                worst = 1e8
            expo = fl.spec.error_exponent
            n = math.ceil(n * max(1.5, (worst / SAFETY ** round(1 / expo)) ** expo))
        raise SimulationError(f"phase {k + 1}: no step meets the tolerance over T = {T:.3g}")

    def apply_reset(self, k: int, z, p):
        """(x-, x+ = Delta(x-), E before, E after) at the end of phase k, z = (x, E_d)."""
        fl = self.flows[k]
        fl.ws.p[:] = p
        ze, zr, (_, _, _, Eb, Ea) = fl.event(z, 0.0, 0.0, newton=False)
        return ze.copy(), zr.copy(), Eb, Ea

    def timed(self, x0, p, durations) -> Stride:
        """Integrate each phase for the given duration; report guard residuals at those times."""
        x, p = self._check_inputs(x0, p)
        if len(durations) != len(self.pattern.phases):
            raise SimulationError(f"{len(durations)} durations for "
                                  f"{len(self.pattern.phases)} phases")
        z = np.append(x, 0.0)
        t, records, residuals = 0.0, [], []
        for k, T in enumerate(durations):
            if not T >= 0:
                raise SimulationError(f"negative duration {T} for phase {k + 1}")
            ze, g = self.integrate(k, z, p, float(T))
            residuals.append(g)
            t += T
            ze, zr, Eb, Ea = self.apply_reset(k, ze, p)
            records.append(EventRecord(self._event_names[k], t, ze[:self.nx],
                                       zr[:self.nx], Eb, Ea))
            z = zr
        return Stride(x.copy(), records, np.array([0.0]), z[None, :self.nx], [0],
                      {"dissipated": float(z[self.nx])}, residuals)


@functools.lru_cache(maxsize=8)
def _hermite_root(ga: float, gpa: float, gb: float, gpb: float, h: float) -> float:
    """A root in (0, h) of the cubic Hermite interpolant of g(0) = ga > 0 >= g(h) = gb with
    slopes gpa, gpb: Newton on s in [0, 1] from the secant root, kept in the bracket (the
    crossing step's is asked for by the dip search and again by the event's location)."""
    a, b, c, e = rk.hermite_cubic(ga, gpa, gb, gpb, h)
    lo, hi = 0.0, 1.0
    s = ga / (ga - gb) if ga != gb else 1.0
    for _ in range(12):
        ps = a + s * (b + s * (c + s * e))
        if ps > 0:
            lo = s
        else:
            hi = s
        dp = b + s * (2 * c + 3 * s * e)
        sn = s - ps / dp if dp != 0 else 0.5 * (lo + hi)
        if not lo < sn < hi:
            sn = 0.5 * (lo + hi)
        if abs(sn - s) < 1e-15:
            s = sn
            break
        s = sn
    return s * h


def _hermite_minimum(ga: float, gpa: float, gb: float, gpb: float, h: float) -> float:
    """The interior minimum s in (0, 1) of the cubic Hermite interpolant p of g(0) = ga,
    g(h) = gb with slopes gpa < 0 < gpb (p'(s) = 0 between them)."""
    _, b, c, e = rk.hermite_cubic(ga, gpa, gb, gpb, h)
    lo, hi = 0.0, 1.0                 # p'(0) = b < 0 < p'(1): bisection-safeguarded Newton
    s = 0.5
    for _ in range(40):
        dp = b + s * (2 * c + 3 * s * e)
        if dp < 0:
            lo = s
        else:
            hi = s
        ddp = 2 * c + 6 * s * e
        sn = s - dp / ddp if ddp > 0 else 0.5 * (lo + hi)
        if not lo < sn < hi:
            sn = 0.5 * (lo + hi)
        if abs(sn - s) < 1e-14:
            s = sn
            break
        s = sn
    return s


def _crossing_from_above(G, K: int, t0: float, h: float, t_min: float) -> int:
    """Steps before the first step i of a chunk whose guard goes from > 0 to <= 0 and ends
    at t0 + i h >= t_min (K: none)."""
    g = G[:K + 1].tolist()
    for i in range(1, K + 1):
        if g[i - 1] > 0 >= g[i] and t0 + i * h >= t_min:
            return i - 1
    return K


def _chunk_size(wanted: int) -> int:
    """The smallest chunk holding `wanted` steps (the largest chunk if none does). A phase's
    chunks hold the steps it took on the last stride, then, past them, as many again as it has
    taken beyond them (chunks doubling: the steps a chunk computes past its guard's crossing
    are discarded, at most as many as the phase's overrun); a phase the guard crosses from
    above ('through') takes one step a call past them (its chunks' errors count every step)."""
    for c in CHUNKS:
        if c >= wanted:
            return c
    return CHUNKS[-1]


def mirrored(pattern: HybridPattern) -> HybridPattern:
    """The same pattern with the legs exchanged by the model's symmetry (the second half of a
    symmetric stride)."""
    sym = pattern.model.leg_symmetry()
    tokens = []
    for k, ev in enumerate(pattern.events):
        mark = "=" if k in pattern.may_vanish else ""
        if ev.kind == "apex":
            tokens.append("Apex")
        else:
            tokens.append(mark + Event(ev.kind, tuple(sym.leg(l) for l in ev.legs)).name)
    return HybridPattern.from_events(pattern.model, pattern.name + "_mirrored", tokens,
                                     pattern.symmetry)


class StridesFailed(SimulationError):
    """A stride failed: `strides` holds the ones simulated before it; `at_start` says the
    given start state itself was invalid (bad input rather than a failed computation)."""

    def __init__(self, message: str, strides: list, at_start: bool):
        super().__init__(message)
        self.strides, self.at_start = strides, at_start


def ground_forces(sim: Simulator, stride: Stride, p) -> np.ndarray:
    """Vertical ground reaction force lambda_y of every leg at the stride's samples
    (len(times) x legs; 0 for a leg in flight), from the contact forces of each sample's mode."""
    legs = sim.legs
    p = np.asarray(p, float)
    out = np.zeros((len(stride.times), len(legs)))
    for n, (x, k) in enumerate(zip(stride.states, stride.modes)):
        phase = sim.pattern.phases[k]
        if not phase.contact:
            continue
        c, s = phase.flags(legs)
        lam = np.ravel(np.asarray(sim.cm.mode("contact_force", c)(x, p, s), float))
        for i, leg in enumerate(legs):
            if leg in phase.contact:
                out[n, i] = lam[2 * i + 1]
    return out


def stride_label(i: int, halves: bool) -> str:
    """The name of simulate_strides' i-th record (from 0): 'stride n', or for a half-stride
    pattern 'stride n, first half' / 'second half'."""
    if not halves:
        return f"stride {i + 1}"
    return f"stride {i // 2 + 1}, {'first' if i % 2 == 0 else 'second'} half"


def simulate_strides(cm: CompiledModel, pattern: HybridPattern, x0, p, strides: int = 1,
                     tol: float = 1e-12, max_step: float | None = None) -> list[Stride]:
    """N full strides; a half-stride ('swap') pattern is followed by its mirror image (2N
    half strides). A failing stride raises StridesFailed with the strides before it."""
    seq = [Simulator(cm, pattern, tol, max_step)]
    if pattern.symmetry == "swap":
        seq.append(Simulator(cm, mirrored(pattern), tol, max_step))
    out, x = [], np.asarray(x0, float)
    for _ in range(strides):
        for sim in seq:
            try:
                st = sim.stride(x, p)
            except SimulationError as e:
                raise StridesFailed(f"{stride_label(len(out), len(seq) == 2)}: {e}", out,
                                    not out and getattr(e, "at_start", False)) from None
            out.append(st)
            x = st.end
    return out
