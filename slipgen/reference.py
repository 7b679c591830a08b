"""The reference method: the thesis's approach done well in Python.

Right-hand sides lambdified from the same sympy mechanics (numpy), the KKT system assembled and
solved with numpy per call, event-based integration with scipy's solve_ivp (DOP853, terminal
events in the thesis's fixed order), periodic orbits by scipy.optimize.fsolve on
res(X) = P(X) - X (thesis 3.3.1, with l_thrust an unknown and one state fixed) and the
monodromy by central differences (thesis 2.6).

This path shares nothing with the CasADi code but the sympy derivation: the tests use it as an
independent check, the benchmarks as the baseline.
"""
from __future__ import annotations

import numpy as np
import scipy.integrate as si
import scipy.optimize as so
import sympy as sp

from .errors import SimulationError
from .hybrid import HybridPattern
from .mechanics import Mechanics
from .model import Model


class ReferenceModel:
    """numpy functions of one model, from sympy.lambdify."""

    def __init__(self, model: Model):
        self.model = model
        me = Mechanics(model)
        self.me = me
        args = [list(me.q), list(me.qd), me.p, me.thrust]
        lam = lambda e: sp.lambdify(args, e, "numpy")  # noqa: E731
        self.n = model.nq
        self.L = len(model.legs)
        self.M = lam(me.M)
        self.force = lam(-(me.b + me.dUe + me.damping))
        self.J = [lam(t.J) for t in me.legs]
        self.Jdqd = [lam(t.Jdqd) for t in me.legs]
        self.foot = [lam(t.foot) for t in me.legs]
        self.rate = [lam(t.length_rate) for t in me.legs]
        self.flight = [(lam(t.flight_rows), lam(t.flight_rhs), t.flight_coords)
                       if t.leg.massless else None for t in me.legs]
        self.liftoff_state = [{k: lam(v) for k, v in t.liftoff_state.items()}
                              if t.leg.massless else {} for t in me.legs]
        self.energy = lam(sp.Matrix([me.kinetic, me.gravitational, me.elastic]))
        self.power = lam(sp.Matrix([me.rayleigh * 2]))
        self.iy = model.q.index(model.vertical)

    def _kkt(self, q, qd, p, s, c, velocity):
        n, L = self.n, self.L
        A = np.zeros((n + 2 * L, n + 2 * L))
        A[:n, :n] = self.M(q, qd, p, s)
        rhs = np.zeros(n + 2 * L)
        rhs[:n] = (A[:n, :n] @ qd) if velocity else np.ravel(self.force(q, qd, p, s))
        for i in range(L):
            r = slice(n + 2 * i, n + 2 * i + 2)
            if c[i]:
                J = np.asarray(self.J[i](q, qd, p, s), float)
                A[:n, r] = -J.T
                A[r, :n] = J
                if not velocity:
                    rhs[r] = -np.ravel(self.Jdqd[i](q, qd, p, s))
            else:
                A[r, r] = np.eye(2)
                fl = self.flight[i]
                if fl is not None:
                    R, rr, idx = fl
                    R = np.asarray(R(q, qd, p, s), float)
                    rr = np.ravel(rr(q, qd, p, s))
                    for k, j in enumerate(idx):
                        A[j, :] = 0
                        if velocity:
                            A[j, j] = 1
                            rhs[j] = qd[j]
                        else:
                            A[j, :n] = R[k]
                            rhs[j] = rr[k]
        return A, rhs

    def dynamics(self, x, p, c, s):
        q, qd = x[:self.n], x[self.n:]
        A, rhs = self._kkt(q, qd, p, s, c, False)
        z = np.linalg.solve(A, rhs)
        return np.concatenate([qd, z[:self.n]]), z[self.n:]

    def impact(self, x, p, c):
        q, qd = x[:self.n], x[self.n:]
        A, rhs = self._kkt(q, qd, p, [0.0] * self.L, c, True)
        return np.concatenate([q, np.linalg.solve(A, rhs)[:self.n]])

    def liftoff(self, x, p, legs):
        x = x.copy()
        q, qd = x[:self.n], x[self.n:]
        for i in legs:
            for k, f in self.liftoff_state[i].items():
                x[k] = float(f(q, qd, p, [0.0] * self.L))
        return x


class ReferenceSimulator:
    """Event-based strides with solve_ivp (thesis 3.3.2) on the lambdified dynamics."""

    def __init__(self, ref: ReferenceModel, pattern: HybridPattern, rtol=1e-12, atol=1e-12,
                 method: str = "DOP853"):
        self.ref = ref
        self.pattern = pattern
        self.rtol, self.atol = rtol, atol
        self.method = method          # a solve_ivp method: DOP853, or RK45 (MATLAB's ode45)
        self.legs = ref.model.leg_names

    def _guard(self, event, c, s, p):
        ref, n = self.ref, self.ref.n
        if event.kind == "apex":
            return lambda t, x: x[n + ref.iy]
        i = self.legs.index(event.legs[0])
        if event.kind == "touchdown":
            return lambda t, x: float(np.ravel(ref.foot[i](x[:n], x[n:], p, s))[1])
        if event.kind == "thrust":
            return lambda t, x: -float(ref.rate[i](x[:n], x[n:], p, s))
        return lambda t, x: float(ref.dynamics(x, p, c, s)[1][2 * i + 1])

    def stride(self, x0, p, t_max=200.0):
        """End state and event times of one pass through the pattern."""
        x = np.asarray(x0, float).copy()
        t0, times = 0.0, []
        phases = self.pattern.phases
        for k, ph in enumerate(phases):
            c, s = ph.flags(self.legs)
            g = self._guard(ph.end, c, s, p)
            g.terminal, g.direction = True, -1

            def rhs(t, y, c=c, s=s):
                return self.ref.dynamics(y, p, c, s)[0]

            sol = si.solve_ivp(rhs, (t0, t0 + t_max), x, method=self.method, events=g,
                               rtol=self.rtol, atol=self.atol)
            if sol.status != 1:
                raise SimulationError(f"reference: no {ph.end.name} event")
            t0 = float(sol.t_events[0][0])
            x = sol.y_events[0][0].copy()
            times.append(t0)
            after = phases[k + 1] if k + 1 < len(phases) else phases[0]
            if ph.end.kind == "touchdown":
                x = self.ref.impact(x, p, after.flags(self.legs)[0])
            elif ph.end.kind == "liftoff":
                x = self.ref.liftoff(x, p, [self.legs.index(l) for l in ph.end.legs])
        return x, times


def fsolve_orbit(sim: ReferenceSimulator, section: list[int], fixed: dict[int, float],
                 x_template: np.ndarray, p: np.ndarray, control_index: int | None,
                 guess: np.ndarray, swap: list[int] | None = None, xtol: float = 1e-10):
    """Thesis 3.3.1: fsolve on res = P(X) - X over the section states and l_thrust.

    Unknowns: the section states not in `fixed` and, if given, the control; equations: the
    periodicity of every section state. Returns (solution vector, number of strides simulated).
    """
    free = [i for i in section if i not in fixed]
    count = [0]

    def unpack(v):
        x = x_template.copy()
        for i, val in fixed.items():
            x[i] = val
        x[free] = v[:len(free)]
        pp = p.copy()
        if control_index is not None:
            pp[control_index] = v[len(free)]
        return x, pp

    def res(v):
        x, pp = unpack(v)
        count[0] += 1
        try:
            xe, _ = sim.stride(x, pp)
        except SimulationError:
            return np.full(len(section), 1e3)
        if swap is not None:
            xe = xe[swap]
        return xe[section] - x[section]

    sol, info, ier, msg = so.fsolve(res, guess, full_output=True, xtol=xtol)
    return sol, count[0], ier == 1


def monodromy_central(sim: ReferenceSimulator, section: list[int], x0: np.ndarray,
                      p: np.ndarray, step: float = 1e-5, swap: list[int] | None = None
                      ) -> np.ndarray:
    """Thesis eq. (2.6) on this simulator's stride map, over the section states (2n strides)."""
    from .floquet import central_differences

    x_full = np.asarray(x0, float)

    def P(z):
        x = x_full.copy()
        x[section] = z
        xe, _ = sim.stride(x, p)
        return (xe[swap] if swap is not None else xe)[section]

    return central_differences(P, x_full[section], step)
