"""Multiple shooting with timing variables: periodic orbits of any HybridPattern.

Unknowns w = (z0, T_1..T_P, nodes, u, free parameters):

    z0      the apex state on the Poincare section (all states but x and dy; dy = 0 there);
            with symmetry 'tied' only one state of each pair the symmetry S exchanges (the other
            is its signed copy; states S negates are 0)
    T_k     phase durations (timing variables, thesis 3.3.3)
    nodes   the full state at the start of every shooting segment but the first; phase k is
            split into m_k segments of duration T_k / m_k
    u       the controls (l_thrust) and any parameter freed for continuation

Equations R(w) = 0:

    continuity    node_{j+1} - Phi(node_j, T_k / m_k) = 0      inside a phase
                  node_{j+1} - Delta(Phi(node_j, T_k / m_k)) = 0  across an event (reset Delta)
    guards        g_k(x(end of phase k)) = 0                    one per phase
    periodicity   section(S x_end) - z0 = 0                     S = leg swap for 'swap' gaits
    fixes         y - v, energy(x0) - v, u - v, ...             one per --fix

Conservative models have energy as a first integral, so one periodicity row (y) is implied by
the others and is dropped. Phi is a fixed-step Runge-Kutta integration inside the CasADi graph
(folded calls of compiled steps with exact Jacobians, steps.py; explicit, or implicit Radau
IIA on a stiff phase), so R and its exact Jacobian are CasADi functions.
"""
from __future__ import annotations

import dataclasses
from functools import cached_property

import casadi as ca
import numpy as np

from . import rk
from .calls import NumericFunction
from .codegen import CompiledModel
from .errors import ModelError
from .hybrid import MIN_SWING_FRACTION, HybridPattern
from .modelinfo import leg_index
from .steps import compiled_steps, compiled_xdot, split_params

FULLY_COMPRESSED = 0.01   # a stance leg shorter than this fraction of l_0 is fully compressed
HERMITE_SAMPLES = (0.25, 0.5, 0.75)   # fractions of an RK step where the leg length is bounded
SWING_REPORT = "swing foot height"    # a margin reported, not enforced (swing through ground)

@dataclasses.dataclass
class Discretisation:
    """Shooting segments per phase, Runge-Kutta steps per segment and the scheme: `method` for
    every phase, or per phase `methods` (an implicit scheme for a stiff phase, rk.IMPLICIT).

    Steps are equal, except in the first segment of a phase with first[k] < 1: there they grow
    geometrically by rk.GROWTH from first[k] times the segment's later step up to it,
    resolving the fast transient a stiff mode starts with after a mode switch."""

    segments: list[int]
    steps: list[int]
    method: str = "rk4"
    methods: list[str] | None = None
    first: list[float] | None = None

    def phase_method(self, k: int) -> str:
        return self.methods[k] if self.methods else self.method

    def step_fractions(self, k: int, j: int) -> np.ndarray:
        """The steps of segment j of phase k as fractions of the segment's duration."""
        N = self.steps[k]
        w = np.ones(N)
        q = self.first[k] if self.first and j == 0 else 1.0
        i = 0
        while q < 1.0 and i < N:
            w[i], q, i = q, q * rk.GROWTH, i + 1
        return w / w.sum()

    @staticmethod
    def ramp_steps(first: float) -> int:
        """The number of growing steps step_fractions starts with."""
        n, q = 0, first
        while q < 1.0:
            n, q = n + 1, q * rk.GROWTH
        return n

    def graded(self, k: int) -> bool:
        return bool(self.first) and self.first[k] < 1.0

    def key(self) -> tuple:
        return (tuple(self.segments), tuple(self.steps), self.method,
                tuple(self.methods) if self.methods else None,
                tuple(self.first) if self.first else None)

    def to_dict(self) -> dict:
        d = {"segments": list(self.segments), "steps": list(self.steps),
             "method": self.method}
        if self.methods:
            d["methods"] = list(self.methods)
        if self.first:
            d["first"] = [float(q) for q in self.first]
        return d

    @property
    def order(self) -> int:
        """The lowest order of the phases' schemes (the mesh error's rate in the step)."""
        return min(rk.order(self.phase_method(k)) for k in range(len(self.segments)))


def _in_sequence(step):
    """F(x, U, R) -> [x_1 .. x_N], x_n = step(x_{n-1}, U[:, n-1], R[:, n-1])[0]: an RK step
    (an implicit one outputs x+ and its stages) unrolled over the columns of U."""
    def F(x, U, R):
        out = []
        for n in range(U.shape[1]):
            x = step(x, U[:, n], R[:, n])
            x = x[0] if isinstance(x, (list, tuple)) else x
            out.append(x)
        return ca.horzcat(*out)
    return F


class ShootingProblem:
    """The shooting system of one model and pattern, with its unknown layout."""

    def __init__(self, cm: CompiledModel, pattern: HybridPattern, disc: Discretisation,
                 free_params: tuple[str, ...] = (), step_builder=None):
        """step_builder(cm, modes, method, free) -> {mode: RK step function}; by default the
        compiled steps (steps.compiled_steps)."""
        self.cm = cm
        self.step_builder = step_builder or compiled_steps
        self.model = m = cm.model
        self.pattern = pattern
        self.disc = disc
        self.n, self.nx = m.nq, m.nx
        self.np = len(m.params)
        self.legs = m.leg_names
        self.P = len(pattern.phases)
        if len(disc.segments) != self.P or len(disc.steps) != self.P or \
                (disc.methods and len(disc.methods) != self.P) or \
                (disc.first and len(disc.first) != self.P):
            raise ModelError("discretisation must give segments and steps (and methods, if "
                             "any) for every phase")
        for k in range(self.P):
            rk.tableau(disc.phase_method(k))            # ValueError: an unknown scheme
        names = m.state_names
        ix = m.q.index(m.forward) if m.forward is not None else None
        iy = m.q.index(m.vertical)
        self.stance0 = [i for i, leg in enumerate(self.legs) if leg in pattern.section_contact]
        held = set(m.held_in_flight([self.legs[i] for i in range(len(self.legs))
                                     if i not in self.stance0]))
        self.section = [i for i in range(self.nx) if i not in (ix, self.n + iy) and i not in held]
        sym = m.leg_symmetry() if pattern.symmetry else None
        self.swap = list(sym.perm) if sym else list(range(self.nx))
        self.swap_sign = list(sym.sign) if sym else [1.0] * self.nx
        self.tied_partner: dict[int, tuple[int, float]] = {}
        if pattern.symmetry == "tied":
            # x = S x: of each pair of exchanged states the first is free, the other its
            # signed copy; a state S negates is 0
            self.free_section = []
            for i in self.section:
                j, sg = self.swap[i], self.swap_sign[i]
                if j == i and sg > 0 or j > i:
                    self.free_section.append(i)
                elif j < i:
                    self.tied_partner[i] = (j, sg)
        else:
            self.free_section = list(self.section)
        self.section_names = [names[i] for i in self.section]
        self.z_names = [names[i] for i in self.free_section]
        self.controls = list(m.control_names)
        for fp in free_params:
            m.param(fp)  # raises for unknown names
        self.free = self.controls + [fp for fp in free_params if fp not in self.controls]
        self.free_idx = [m.param_names.index(f) for f in self.free]
        self.scales = self.model.scales()
        self._last_summary = None
        # a foot on the ground at the section: its height and velocity vanish there (three
        # section rows per stance leg), and the periodicity rows of three of the leg's states
        # are implied (the end state lies on the same constraint manifold)
        self.dependent = self._dependent_states()
        self.periodic_rows = [i for i in self.free_section if i not in self.dependent]
        if m.conservative:
            self.periodic_rows.remove(iy)  # implied by energy conservation
        self.independent = [a for a, i in enumerate(self.free_section) if i not in self.dependent]
        self.chart_names = [self.z_names[a] for a in self.independent]
        self._layout()

    def apply_swap(self, x):
        """S x (the identity for patterns without symmetry); x a numpy vector or a list."""
        if isinstance(x, (list, tuple)):
            return [x[j] if sg > 0 else -x[j] for j, sg in zip(self.swap, self.swap_sign)]
        return np.asarray(self.swap_sign) * np.asarray(x)[self.swap]

    CONTACT_FIELDS = ("foot_y", "foot_dx", "foot_dy")

    def _dependent_states(self) -> list[int]:
        """Per stance leg at the section, three free section states (preferring the leg's
        length, angle rate and length rate) whose columns of d(foot_y, foot_dx, foot_dy)/dx are
        independent at a reference state (body at height l, legs vertical at rest length)."""
        if not self.stance0:
            return []
        m = self.model
        if self.pattern.symmetry == "tied":
            raise ModelError("a tied pattern must start with its legs in flight")
        names = m.state_names
        x = np.zeros(self.nx)
        L = self.scales["length"]
        x[m.q.index(m.vertical)] = L
        pref = {}
        for leg in m.legs:
            for role, c in (("length", leg.length), ("angle", leg.angle)):
                if str(c) in names[:self.n]:
                    pref[str(c)] = role
                    if role == "length":
                        x[names.index(str(c))] = L
        p = np.array(m.param_vector(), float)
        X = ca.MX.sym("x", self.nx)
        lg = self.cm.functions["legs"](X, p)
        body = {m.q.index(c) for c in (m.forward, m.vertical) if c is not None}
        body |= {self.n + i for i in list(body)}
        chosen: list[int] = []
        for i in self.stance0:
            rows = ca.vertcat(*[lg[leg_index(i, f)] for f in self.CONTACT_FIELDS])
            Jc = np.array(ca.Function("c", [X], [ca.jacobian(rows, X)])(x), float)
            rank = {"length": 0, "d_angle": 1, "d_length": 2, "angle": 3}

            def order(j):
                n = names[j]
                key = pref.get(n) if j < self.n else (
                    "d_" + pref[n[1:]] if n[1:] in pref else None)
                return rank.get(key, 4)
            cands = sorted((j for j in self.free_section if j not in body and j not in chosen),
                           key=order)
            mine: list[int] = []
            for j in cands:
                trial = mine + [j]
                if np.linalg.matrix_rank(Jc[:, trial], tol=1e-9) == len(trial):
                    mine = trial
                if len(mine) == len(self.CONTACT_FIELDS):
                    break
            if len(mine) < len(self.CONTACT_FIELDS):
                raise ModelError(f"pattern {self.pattern.name}: cannot start with leg "
                                 f"{self.legs[i]} in stance (its foot constraints are not "
                                 "independent of the section states)")
            chosen += mine
        return chosen

    def section_constraints(self, x0, p):
        """Foot height and velocity of every leg in stance at the section (scaled)."""
        lg = self.cm.functions["legs"](x0, p)
        sc = self.scales
        rows = []
        for i in self.stance0:
            rows += [lg[leg_index(i, "foot_y")] / sc["length"],
                     lg[leg_index(i, "foot_dx")] / sc["velocity"],
                     lg[leg_index(i, "foot_dy")] / sc["velocity"]]
        return ca.vertcat(*rows) if rows else ca.MX(0, 1)

    def guard_scale(self, event) -> float:
        sc = self.scales
        return {"touchdown": sc["length"], "thrust": sc["velocity"], "liftoff": sc["force"],
                "apex": sc["velocity"]}[event.kind]

    # -- layout -------------------------------------------------------------------------------
    def _layout(self):
        nz, P = len(self.free_section), self.P
        self.S = sum(self.disc.segments)
        self.i_z = slice(0, nz)
        self.i_T = slice(nz, nz + P)
        off = nz + P
        self.i_nodes = slice(off, off + self.nx * (self.S - 1))
        off += self.nx * (self.S - 1)
        self.i_u = slice(off, off + len(self.free))
        self.nw = off + len(self.free)
        self.n_internal = self.nx * (self.S - 1) + P      # continuity and guard rows
        self.n_contact = len(self.CONTACT_FIELDS) * len(self.stance0)
        self.n_eq_base = self.n_internal + len(self.periodic_rows) + self.n_contact

    def equation_names(self, fixes: list[str]) -> list[str]:
        names = []
        seg = 0
        ev = self.pattern.event_names
        for k, mk in enumerate(self.disc.segments):
            for j in range(mk):
                seg += 1
                if seg < self.S:
                    where = f"after {ev[k]}" if j == mk - 1 else f"in phase {k + 1}"
                    names += [f"continuity {where}: {s}" for s in self.model.state_names]
        names += [f"guard {e}" for e in ev]
        st = self.model.state_names
        names += [f"periodicity {st[i]}" for i in self.periodic_rows]
        names += [f"section contact {self.legs[i]}: {f}" for i in self.stance0
                  for f in self.CONTACT_FIELDS]
        return names + [f"fix {f}" for f in fixes]

    def start_state(self, z, p):
        """Full apex state from section unknowns: x = 0, dy = 0, tied legs copied, states held
        by massless legs in flight set by the liftoff reset."""
        lib = ca if isinstance(z, (ca.MX, ca.SX)) else np
        parts = []
        zi = {i: k for k, i in enumerate(self.free_section)}
        for i in range(self.nx):
            if i in zi:
                parts.append(z[zi[i]])
            elif i in self.tied_partner:  # tied: the partner's signed copy
                j, sg = self.tied_partner[i]
                parts.append(sg * z[zi[j]])
            else:
                parts.append(0.0 if lib is np else ca.MX(0))
        mask = [0.0 if i in self.stance0 else 1.0 for i in range(len(self.legs))]
        if lib is ca:
            return self.cm.functions["liftoff"](ca.vertcat(*parts), p, mask)
        return self.cm.call("liftoff", np.array(parts, float), p, mask)

    def full_params(self, w, p_fixed):
        """Parameter vector with the free entries (controls, freed parameters) from w."""
        if isinstance(w, ca.MX):
            parts = [p_fixed[i] for i in range(self.np)]
            for k, i in enumerate(self.free_idx):
                parts[i] = w[self.i_u][k]
            return ca.vertcat(*parts)
        p = np.array(p_fixed, float).copy()
        p[self.free_idx] = np.asarray(w)[self.i_u]
        return p

    # -- integration ----------------------------------------------------------------------------
    @cached_property
    def _segment_funcs(self):
        """Per phase: F(x, U, R) -> the states after each of N compiled RK steps (steps.py;
        nx x N, step n with the columns U[:, n], R[:, n]) of its scheme, and N. The steps are
        called one by one: the same function as CasADi's map of them, whose derivative was
        measured to cost twice the steps' own Jacobians for an implicit step (whose second
        output is its stages) and 10-25% more for the explicit ones (the shooting Jacobian of
        nc_hopper, Gan's RP, nc_biped and quad_bound, the values identical)."""
        modes = [tuple(tuple(v) for v in ph.flags(self.legs)) for ph in self.pattern.phases]
        methods = [self.disc.phase_method(k) for k in range(self.P)]
        steps = {}
        for meth in sorted(set(methods)):
            mine = sorted({mo for mo, me in zip(modes, methods) if me == meth})
            for mode, f in self.step_builder(self.cm, mine, meth, tuple(self.free_idx)).items():
                steps[mode, meth] = f
        return [(_in_sequence(steps[mode, meth]), N)
                for mode, meth, N in zip(modes, methods, self.disc.steps)]

    def path_conditions(self, phase, X, p, last_segment, segment=None, start=None):
        """Physical margins at the RK states X (nx x N) of one segment, one row vector per
        condition (name, values); < 0 is a violation.

        stance legs: length > 1% of the rest length (a fully compressed spring; polar
        coordinates are singular at l = 0), vertical contact force >= 0 (liftoff end excluded);
        legs in flight: foot height >= 0 (the touchdown end excluded) for a leg the model does
        not let swing through the ground (Model.swings_through_ground); otherwise the foot
        height is reported ('swing foot height', SWING_REPORT), not enforced, except (with
        segment = (j, m): segment j of the phase's m) past the minimum swing time before the
        leg's own touchdown: a foot swinging through the ground lands at its phase's touchdown
        only if it does not cross the ground downwards earlier, after that fraction of the
        phase (hybrid.MIN_SWING_FRACTION, the event-based stride's schedule).

        With start = (x_a, H), the segment's start state and its steps' sizes (1 x N), a stance
        leg's length is also bounded between the RK states: the cubic Hermite interpolant of
        (l, dl/dt) on each step, sampled at HERMITE_SAMPLES of it (the shortest length falls
        between states; on a steep stance near full compression the states alone had passed
        a leg through zero, l = -3e-4 with every state above 1%).
        """
        c, s = phase.flags(self.legs)
        legs = self.cm.functions["legs"].map(X.shape[1])(X, p)
        out = []
        inner = X[:, :-1] if last_segment and X.shape[1] > 1 else X
        lg = self.cm.functions["legs"].map(inner.shape[1])(inner, p) if inner.shape[1] else None
        for i, leg in enumerate(self.legs):
            if leg in phase.contact:
                length = legs[leg_index(i, "length"), :] / self.scales["length"]
                if start is not None:
                    length = ca.horzcat(length, self._between_states(i, legs, p, *start))
                out.append(("leg length " + leg, length - FULLY_COMPRESSED))
                if inner.shape[1]:
                    lam = self.cm.mode("contact_force", c).map(inner.shape[1])(inner, p, s)
                    out.append(("contact force " + leg,
                                lam[2 * i + 1, :] / self.scales["force"]))
            elif lg is not None:
                out.append((f"{'foot height' if self._strict(leg) else SWING_REPORT} {leg}",
                            lg[leg_index(i, "foot_y"), :] / self.scales["length"]))
        event = phase.end
        if segment is not None and lg is not None and event.kind == "touchdown" and \
                not any(self._strict(leg) for leg in event.legs):
            j, m = segment
            N = X.shape[1]
            cols = [n for n in range(inner.shape[1])
                    if (j * N + n + 1) / (m * N) >= MIN_SWING_FRACTION
                    and not (last_segment and n == N - 1)]
            if cols:
                out += [(f"foot height {leg} before its touchdown (after the minimum swing "
                         f"time)", lg[leg_index(self.legs.index(leg), "foot_y"), cols]
                         / self.scales["length"]) for leg in event.legs]
        return out

    def _between_states(self, i, legs_X, p, x_a, H):
        """Leg i's length / l_0 on each RK step of a segment (states x_a, then the RK states
        whose leg quantities legs_X are), from the cubic Hermite interpolant of its length and
        rate at the step's ends, at the fractions HERMITE_SAMPLES of the step (1 x N *
        len(HERMITE_SAMPLES))."""
        lg = ca.horzcat(self.cm.functions["legs"](x_a, p), legs_X)
        L = self.scales["length"]
        l, dl = lg[leg_index(i, "length"), :] / L, lg[leg_index(i, "length_rate"), :] / L
        la, lb = l[:, :-1], l[:, 1:]
        da, db = dl[:, :-1] * H, dl[:, 1:] * H
        out = []
        for t in HERMITE_SAMPLES:
            h00, h10, h01, h11 = rk.hermite_basis(t)
            out.append(h00 * la + h10 * da + h01 * lb + h11 * db)
        return ca.horzcat(*out)

    def _touchdown_margins(self, phase, xe, p):
        """A touchdown crosses its guard downwards: foot vertical velocity dy_f < 0 at the
        event (margin -dy_f / sqrt(g l)). At dy_f = 0 the touchdown grazes; past it the orbit
        would land a foot rising from below the ground, which no event-based stride does (the
        family ends there, a physical limit)."""
        event = phase.end
        if event.kind != "touchdown":
            return []
        legs = self.cm.functions["legs"](xe, p)
        return [(f"touchdown of {leg} with the foot falling",
                 -legs[leg_index(self.legs.index(leg), "foot_dy")] / self.scales["velocity"])
                for leg in event.legs]

    def _strict(self, leg: str) -> bool:
        """Is a foot below the ground in flight a violation for this leg?"""
        return not self.model.swings_through_ground(leg)

    def _path_margins(self, phase, X, p, last_segment, segment, start=None):
        """The smallest margin of each path condition over one segment."""
        return [(n, ca.mmin(v))
                for n, v in self.path_conditions(phase, X, p, last_segment, segment, start)]

    # -- the system -----------------------------------------------------------------------------
    @cached_property
    def _graph(self):
        w = ca.MX.sym("w", self.nw)
        pf = ca.MX.sym("p", self.np)
        p = self.full_params(w, pf)
        z = w[self.i_z]
        T = w[self.i_T]
        nodes = ca.reshape(w[self.i_nodes], self.nx, self.S - 1) if self.S > 1 else None
        r = pf[split_params(self.np, tuple(self.free_idx))]        # fixed parameters
        x = self.start_state(z, p)
        x0 = x
        iy = self.model.q.index(self.model.vertical)
        apex_margin = None
        cont, guards, ends, margins = [], [], [], []
        segments, afters = [], []
        seg = 0
        for k, phase in enumerate(self.pattern.phases):
            F, N = self._segment_funcs[k]
            mk = self.disc.segments[k]
            u = ca.vertcat(T[k] / (mk * N), w[self.i_u])        # (h, free parameters)
            for j in range(mk):
                if j == 0 and self.disc.graded(k):
                    U = ca.vertcat((T[k] / mk) * ca.DM(self.disc.step_fractions(k, 0)).T,
                                   ca.repmat(w[self.i_u], 1, N))
                else:
                    U = ca.repmat(u, 1, N)
                Xs = F(x, U, ca.repmat(r, 1, N))
                segments.append((k, j, x, Xs))
                xe = Xs[:, -1]
                last_in_phase = j == mk - 1
                for name, val in self._path_margins(phase, Xs, p, last_in_phase, (j, mk),
                                                    (x, U[0, :])):
                    margins.append((f"{name} in phase {k + 1}", val))
                if last_in_phase:
                    guards.append(self.pattern.guard(self.cm, k, xe, p)
                                  / self.guard_scale(phase.end))
                    for name, val in self._touchdown_margins(phase, xe, p):
                        margins.append((f"{name} at the end of phase {k + 1}", val))
                    if phase.end.kind == "apex" and phase.contact:
                        # dy = 0 in stance may be the lowest point: the apex is a maximum
                        c, s = phase.flags(self.legs)
                        f = compiled_xdot(self.cm, c, s, tuple(self.free_idx))
                        ddy = f(xe, w[self.i_u], r)[self.n + iy]
                        margins.append((f"apex a maximum (body falling next) in phase {k + 1}",
                                        -ddy / self.scales["gravity"]))
                        if k == self.P - 1:
                            apex_margin = margins[-1][1]
                    ends.append(xe)
                    xe = self.pattern.reset(self.cm, k, xe, p)
                    afters.append(xe)
                seg += 1
                if seg < self.S:
                    nxt = nodes[:, seg - 1]
                    cont.append(nxt - xe)
                    x = nxt
                else:
                    x = xe
        x_final = x
        Sx = ca.vertcat(*self.apply_swap([x_final[i] for i in range(self.nx)]))
        periodic = ca.vertcat(*[Sx[i] - x0[i] for i in self.periodic_rows])
        internal = ca.vertcat(*(cont + guards))
        section_end = ca.vertcat(*[Sx[i] for i in self.free_section])
        s0 = self.pattern.phases[0].flags(self.legs)[1]
        energy = ca.sum1(self.cm.functions["energy"](x0, p, s0))  # raw units
        contact = self.section_constraints(x0, p)
        return dict(w=w, pf=pf, p=p, x0=x0, internal=internal, periodic=periodic,
                    contact=contact, apex_margin=apex_margin,
                    guards=ca.vertcat(*guards), section_end=section_end, energy=energy,
                    ends=ends, margins=margins, segments=segments, afters=afters,
                    x_final=x_final)

    def expressions(self) -> dict:
        """The system's CasADi expressions of the unknowns w and fixed parameters pf, for
        building on it (optimisation): p (full parameters), x0 (apex state), internal,
        periodic and guard rows, ends / afters (states before / after each phase's reset),
        segments ((phase, segment, start state, RK states nx x N) per shooting segment),
        x_final (state at the end of the pattern) and margins (name, smallest margin)."""
        return self._graph

    def residual_expr(self, fixes: list[str]):
        """(v, R): the shooting residual with one row per fix, v the fix values."""
        return self._residual(fixes)

    @cached_property
    def _phase_ends(self) -> NumericFunction:
        G = self._graph
        return NumericFunction(ca.Function("phase_ends", [G["w"], G["pf"]],
                                           [ca.horzcat(*G["ends"])]))

    def phase_end_states(self, w, p_fixed) -> np.ndarray:
        """The state at the end of every phase, before its reset (P x nx)."""
        return np.asarray(self._phase_ends(w, p_fixed), float).reshape(self.nx, self.P).T

    def reset(self, k: int, x, p) -> np.ndarray:
        """x+ = Delta_k(x-), the reset after phase k, at full parameters p."""
        return np.asarray(self.pattern.reset(self.cm, k, np.asarray(x, float),
                                             np.asarray(p, float)), float).ravel()

    @cached_property
    def duration_floor(self) -> np.ndarray:
        """Smallest admissible duration per phase: > 0, or >= -1e-12 (round-off) for a phase
        the pattern allows to vanish (a split event's later leg)."""
        return np.array([-1e-12 if k in self.pattern.may_vanish else 0.0
                         for k in range(self.P)])

    def feasible(self, w) -> bool:
        """Every phase duration above its floor (Newton keeps its steps inside)."""
        return bool(np.all(np.asarray(w)[self.i_T] > self.duration_floor))

    def fix_expr(self, name: str):
        """The quantity a --fix NAME=V pins, as an expression of the unknowns."""
        G = self._graph
        if name == "energy":
            return G["energy"] / self.scales["energy"]
        if name in self.z_names:
            return G["w"][self.i_z][self.z_names.index(name)]
        if name in self.free:
            return G["w"][self.i_u][self.free.index(name)]
        if name in self.model.state_names:
            raise ModelError(f"state {name} is not free on the apex section "
                             f"(free: {', '.join(self.z_names)})")
        raise ModelError(f"cannot fix {name!r}: not a section state, free control/parameter "
                         f"or 'energy' (section: {', '.join(self.z_names)}; free: "
                         f"{', '.join(self.free) or 'none'})")

    def quantity_function(self, name: str) -> NumericFunction:
        """(q(w), dq/dw) of a fixable quantity (energy in its own unit, not scaled) as a
        function of (w, p_fixed): the continuation parameter and its gradient."""
        G = self._graph
        expr = self.fix_expr(name)
        if name == "energy":
            expr = expr * self.scales["energy"]
        return NumericFunction(ca.Function("lam", [G["w"], G["pf"]],
                                           [expr, ca.gradient(expr, G["w"])]))

    def _residual(self, fixes: list[str]):
        """(v, R): internal rows, periodicity rows and one row per fix (value v[k])."""
        G = self._graph
        v = ca.MX.sym("v", len(fixes))
        rows = [G["internal"], G["periodic"], G["contact"]]
        if fixes:
            vs = [v[k] / self.scales["energy"] if f == "energy" else v[k]
                  for k, f in enumerate(fixes)]
            rows.append(ca.vertcat(*[self.fix_expr(f) for f in fixes]) - ca.vertcat(*vs))
        return v, ca.vertcat(*rows)

    def residual_only_function(self, fixes: list[str]) -> NumericFunction:
        """R(w, p, v) alone: over 10x cheaper than R with its Jacobian (chord iterations)."""
        G = self._graph
        v, R = self._residual(fixes)
        return NumericFunction(ca.Function("shooting_r", [G["w"], G["pf"], v], [R],
                                           ["w", "p", "v"], ["R"]))

    def residual_function(self, fixes: list[str]) -> NumericFunction:
        """R(w, p, v) and its Jacobian dR/dw; v holds the fix values in order."""
        G = self._graph
        v, R = self._residual(fixes)
        return NumericFunction(ca.Function("shooting", [G["w"], G["pf"], v],
                                           [R, ca.jacobian(R, G["w"])],
                                           ["w", "p", "v"], ["R", "J"]))

    @cached_property
    def section_rows(self) -> list[int]:
        """Free section states without a periodicity row (a conservative model's vertical
        position, implied by the energy)."""
        return [i for i in self.free_section if i not in self.periodic_rows]

    def point_function(self, fixes: list[str]) -> NumericFunction:
        """(R, J, d Z_missing / dw, dE/dz)(w, p, v): the residual and its Jacobian with what a
        continuation point needs besides, from one evaluation: the Jacobian rows of the section
        end states that have no periodicity row (section_rows) and, for a conservative model,
        the apex energy's gradient on the section (else empty)."""
        G = self._graph
        v, R = self._residual(fixes)
        end = G["section_end"]                    # S x_final on the free section states
        missing = ca.vertcat(*[end[self.free_section.index(i)] for i in self.section_rows]) \
            if self.section_rows else ca.MX(0, 1)
        E = G["energy"] if self.model.conservative else ca.MX(0, 1)
        # one Jacobian of the stacked rows: the sweeps through the graph are shared (measured
        # 13 % cheaper than three separate derivatives on extended_slip_hopper)
        nR, nX = R.shape[0], missing.shape[0]
        Jall = ca.jacobian(ca.vertcat(R, missing, E), G["w"])
        dE = Jall[nR + nX:, self.i_z.start:self.i_z.stop].T
        return NumericFunction(ca.Function("shooting_point", [G["w"], G["pf"], v],
                                           [R, Jall[:nR, :], Jall[nR:nR + nX, :], dE],
                                           ["w", "p", "v"], ["R", "J", "JX", "dE"]))

    @cached_property
    def trivial_zeros(self) -> int:
        """The zero multipliers the pattern's structure forces (floquet.count_trivial_zeros)."""
        from .floquet import count_trivial_zeros

        return count_trivial_zeros(self)

    @cached_property
    def i_internal(self) -> np.ndarray:
        """Indices of the unknowns the internal equations G eliminate: durations and nodes."""
        return np.concatenate([np.arange(self.i_T.start, self.i_T.stop),
                               np.arange(self.i_nodes.start, self.i_nodes.stop)])

    @cached_property
    def _section_end_rows(self) -> list[tuple[int, bool, int]]:
        """Per free section state r: (r, periodic, k), Z_r from J's periodicity row n + k (and
        + 1 at z_r) or from JX's row k."""
        rows = {i: k for k, i in enumerate(self.periodic_rows)}
        extra = {i: k for k, i in enumerate(self.section_rows)}
        return [(r, i in rows, self.n_internal + rows[i] if i in rows else extra[i])
                for r, i in enumerate(self.free_section)]

    def monodromy_from(self, J: np.ndarray, JX: np.ndarray, w, p) -> np.ndarray:
        """dP/dz from a point's Jacobians (point_function): its internal rows are G, its
        periodicity rows Z - z (so Z_w = J_per + [I 0]), JX the other section rows of Z; on
        the section's chart when legs stand at the section (floquet.on_chart)."""
        from .floquet import implicit_monodromy, on_chart

        JZ = np.empty((len(self.free_section), self.nw))
        z0 = self.i_z.start
        for r, periodic, k in self._section_end_rows:
            if periodic:
                JZ[r] = J[k]
                JZ[r, z0 + r] += 1.0
            else:
                JZ[r] = JX[k]
        return on_chart(self, w, p, implicit_monodromy(self, J[:self.n_internal], JZ))

    @cached_property
    def stride_map_function(self) -> NumericFunction:
        """(internal residual, section end state, their Jacobians) for implicit monodromy."""
        G = self._graph
        out = [G["internal"], G["section_end"]]
        J = [ca.jacobian(o, G["w"]) for o in out]
        return NumericFunction(ca.Function("stride_map", [G["w"], G["pf"]], out + J))

    @cached_property
    def apex_margin_function(self) -> NumericFunction | None:
        """(-ddy/g, its gradient in w) at the section apex when it lies in stance (it must be
        a maximum), else None."""
        G = self._graph
        m = G["apex_margin"]
        if m is None:
            return None
        return NumericFunction(ca.Function("apex_margin", [G["w"], G["pf"]],
                                           [m, ca.gradient(m, G["w"])]))

    @cached_property
    def _contact_function(self) -> NumericFunction:
        G = self._graph
        C = G["contact"]
        return NumericFunction(ca.Function("contact", [G["w"], G["pf"]],
                                           [C, ca.jacobian(C, G["w"])[:, self.i_z.start:
                                                                     self.i_z.stop]]))

    def chart(self, w, p_fixed) -> np.ndarray:
        """B = dz/dz_i (nz x ni): the section's tangent space in the independent section
        states z_i (all but the dependent states of stance legs, solved from the foot
        constraints C(z) = 0: dz_d = -C_d^-1 C_i dz_i). The identity without stance legs."""
        nz = len(self.free_section)
        B = np.eye(nz)[:, self.independent]
        if not self.stance0:
            return B
        _, Cz = self._contact_function(w, p_fixed)
        Cz = np.asarray(Cz, float).reshape(self.n_contact, nz)
        dep = [a for a in range(nz) if a not in self.independent]
        B[dep, :] = -np.linalg.solve(Cz[:, dep], Cz[:, self.independent])
        return B

    def complete(self, z, w, p_fixed, tol: float = 1e-14) -> np.ndarray:
        """Section unknowns z with the dependent states re-solved (Newton on the foot
        constraints, the rest of w held): a consistent start near z."""
        z = np.array(z, float)
        if not self.stance0:
            return z
        nz = len(self.free_section)
        dep = [a for a in range(nz) if a not in self.independent]
        wk = np.array(w, float)
        for _ in range(20):
            wk[self.i_z] = z
            C, Cz = self._contact_function(wk, p_fixed)
            C = np.asarray(C, float).ravel()
            if np.max(np.abs(C)) < tol:
                break
            Cz = np.asarray(Cz, float).reshape(self.n_contact, nz)
            z[dep] -= np.linalg.solve(Cz[:, dep], C)
        return z

    @cached_property
    def _summary_outputs(self) -> tuple[list[str], list]:
        """Margin names and the summary expressions: margins (< 0 is a violation; phase
        durations are included, a phase of non-positive duration is no orbit), energy, guards,
        periodicity rows and the apex state x0."""
        G = self._graph
        names = [n for n, _ in G["margins"]] + [f"duration of phase {k + 1}"
                                                 for k in range(self.P)]
        vals = ca.vertcat(*[v for _, v in G["margins"]], G["w"][self.i_T])
        return names, [vals, G["energy"], G["guards"], G["periodic"], G["x0"]]

    @cached_property
    def summary_function(self) -> tuple[list[str], NumericFunction]:
        """(margin names, F(w, p) -> summary): one graph evaluation for the physical check and
        the orbit's record."""
        G = self._graph
        names, outs = self._summary_outputs
        return names, NumericFunction(ca.Function("summary", [G["w"], G["pf"]], outs))

    def residual_summary_function(self, fixes: list[str]) -> NumericFunction:
        """(R, summary...)(w, p, v): the residual and the summary in one evaluation, for the
        final Newton step (the summary's path margins cost ~15% of a residual)."""
        G = self._graph
        v, R = self._residual(fixes)
        return NumericFunction(ca.Function("shooting_rs", [G["w"], G["pf"], v],
                                           [R] + self._summary_outputs[1]))

    @staticmethod
    def _summary_key(w, p_fixed) -> tuple:
        return np.asarray(w, float).tobytes(), np.asarray(p_fixed, float).tobytes()

    def remember_summary(self, w, p_fixed, outputs) -> None:
        """Keep a summary evaluated elsewhere (with the residual) for summary(w, p)."""
        self._last_summary = (self._summary_key(w, p_fixed), [np.atleast_1d(a) for a in outputs])

    def summary(self, w, p_fixed) -> list[np.ndarray]:
        """summary_function at (w, p), the last evaluation reused (check, then orbit record)."""
        key = self._summary_key(w, p_fixed)
        entry = self._last_summary                 # one read: safe if threads share problems
        if entry is None or entry[0] != key:
            _, F = self.summary_function
            entry = (key, [np.atleast_1d(a) for a in F(w, p_fixed)])
            self._last_summary = entry
        return entry[1]

    def violations(self, w, p_fixed, tol: float = 1e-9) -> list[tuple[str, float]]:
        names, _ = self.summary_function
        vals = self.summary(w, p_fixed)[0]
        return [(n, float(v)) for n, v in zip(names, vals)
                if v < -tol and not n.startswith(SWING_REPORT)]

    def swing_depths(self, w, p_fixed) -> dict[str, float]:
        """Per leg that swings through the ground on this orbit: the largest depth of its foot
        below the ground in swing (in units of l), sampled at the RK nodes."""
        names, _ = self.summary_function
        vals = self.summary(w, p_fixed)[0]
        out: dict[str, float] = {}
        for n, v in zip(names, vals):
            if n.startswith(SWING_REPORT) and v < 0:
                leg = n[len(SWING_REPORT) + 1:].split(" ")[0]
                out[leg] = max(out.get(leg, 0.0), -float(v))
        return out

    @cached_property
    def _energy_gradient(self) -> NumericFunction:
        G = self._graph
        return NumericFunction(ca.Function(
            "dE", [G["w"], G["pf"]],
            [ca.gradient(G["energy"], G["w"])[self.i_z.start:self.i_z.stop]]))

    def energy_gradient(self, w, p_fixed, raw=None) -> np.ndarray:
        """dE(apex)/dz_i in the independent section states (the chart of `chart`); raw: dE/dz
        on all free section states when already at hand (point_function's dE)."""
        g = np.asarray(self._energy_gradient(w, p_fixed) if raw is None else raw,
                       float).ravel()
        return g @ self.chart(w, p_fixed) if self.stance0 else g

    # -- initial guesses -------------------------------------------------------------------------
    def guess_from_stride(self, stride, p_full: np.ndarray, sim) -> np.ndarray:
        """Unknowns from an event-based stride (nodes by timing-based re-simulation with
        `sim`, a Simulator of this pattern)."""
        w = np.zeros(self.nw)
        x0 = stride.start
        w[self.i_z] = x0[self.free_section]
        times = [0.0] + [e.time for e in stride.events]
        T = np.diff(times)
        w[self.i_T] = T
        w[self.i_u] = p_full[self.free_idx]
        nodes = []
        z = np.append(x0, 0.0)
        for k in range(len(self.pattern.phases)):
            mk = self.disc.segments[k]
            for j in range(mk):
                if j > 0 or k > 0:
                    nodes.append(z[:self.nx].copy())
                if len(nodes) == self.S - 1:
                    break                      # the last segment ends at no node
                z, _ = sim.integrate(k, z, p_full, T[k] / mk, start=j == 0)
                if j == mk - 1:
                    z = sim.apply_reset(k, z, p_full)[1]
        if nodes:
            w[self.i_nodes] = np.concatenate(nodes)
        return w
