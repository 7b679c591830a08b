"""The model's functions as CasADi SX, from its mechanics (mechanics.py).

Every function takes the state x = (q, qd), the parameter vector p (parameters then controls, in
declaration order) and, where it matters, 0/1 thrust flags per leg s. The contact set is part of
the function: one function per set of pinned feet ("mode" bits, one per leg: dynamics_10 has
leg 1 pinned and leg 2 free), so that CasADi sees the KKT system's structure (a flight mode
needs only M's solve).

    dynamics_<mode>(x, p, s)      -> xdot = (qd, qdd)
    dfdx_<mode>(x, p, s)          -> d xdot / dx (the mesh's stiffness rates)
    contact_force_<mode>(x, p, s) -> lambda (2 per leg, zero for legs not in contact)
    impact_<mode>(x, p)           -> x+ after touchdown into that contact set (impulse map 3.11)
    liftoff(x, p, m)          -> x+ after legs in mask m lift off (massless legs: held length)
    legs(x, p)                -> per leg: foot x, foot y, foot dx, foot dy, length, rate, angle
    energy(x, p, s)           -> (kinetic, gravitational, elastic)
    damping_power(x, p)       -> d(qd) . qd  (dissipated power, >= 0)
    damper_powers(x, p)       -> b_i (ds_i/dt)^2 per declared damper (their sum is d . qd),
                                 then tau_j ds_j/dt per joint torque
    constants(p)              -> (total mass, gravity)

qdd and lambda solve the KKT system (C = diag of the contact flags, two per leg)

    [ M        -J^T C ] [qdd   ]   [ -b - dUe/dq^T - d ]
    [ C J       I - C ] [lambda] = [ -C Jd qd          ]

inside the graph. When every coordinate carries inertia (M symmetric positive definite) it is
eliminated through a symbolic LDL^T of M and the contact Schur complement J_c M^-1 J_c^T; with
massless legs, whose inertia rows are replaced by their flight law in flight (mechanics.py), the
whole matrix goes through CasADi's unrolled QR. The impulse map solves the KKT matrix with
right-hand side (M qd-, 0) for the velocity jump.
"""
from __future__ import annotations

from functools import cached_property

import casadi as ca
import sympy as sp

from ..mechanics import Mechanics
from ..model import LEG_FIELDS, Model
from ..modelinfo import template
from .names import COMMON_FUNCTIONS, MODE_FUNCTIONS, function_names, mode_bits  # noqa: F401
from .translate import matrix_to_casadi, to_casadi

# -- symbolic CasADi functions ----------------------------------------------------------------

class SymbolicFunctions:
    """The model's CasADi SX functions (evaluated in CasADi's virtual machine)."""

    def __init__(self, model: Model, mech: Mechanics | None = None):
        model = template(model)
        self.model = model
        self.mech = mech or Mechanics(model)
        n, L = model.nq, len(model.legs)
        self.x = ca.SX.sym("x", 2 * n)
        self.p = ca.SX.sym("p", len(model.params))
        self.c = ca.SX.sym("c", L)
        self.s = ca.SX.sym("s", L)
        self.m = ca.SX.sym("m", L)
        table = {}
        for i, sym in enumerate(list(self.mech.q) + list(self.mech.qd)):
            table[sym] = self.x[i]
        for i, sym in enumerate(self.mech.p):
            table[sym] = self.p[i]
        for i, sym in enumerate(self.mech.thrust):
            table[sym] = self.s[i]
        self._table = table
        self._cache: dict = {}

    def cx(self, e):
        if isinstance(e, sp.MatrixBase):
            return matrix_to_casadi(e, self._table, self._cache)
        return to_casadi(e, self._table, self._cache)

    @cached_property
    def rows(self) -> list[list[int]]:
        """Per leg, the foot directions a contact constrains (Model.contact_rows)."""
        return [self.model.contact_rows(l) for l in self.model.legs]

    @cached_property
    def parts(self) -> dict:
        me = self.mech
        P = {"M": self.cx(me.M), "b": self.cx(me.b), "dUe": self.cx(me.dUe),
             "d": self.cx(me.damping)}
        P["J"] = [self.cx(t.J) for t in me.legs]
        P["Jdqd"] = [self.cx(t.Jdqd) for t in me.legs]
        P["foot"] = [self.cx(t.foot) for t in me.legs]
        P["length"] = [self.cx(t.length) for t in me.legs]
        P["rate"] = [self.cx(t.length_rate) for t in me.legs]
        P["angle"] = [self.cx(t.angle) for t in me.legs]
        P["flight"] = [(self.cx(t.flight_rows), self.cx(t.flight_rhs), t.flight_coords)
                       if t.leg.massless else None for t in me.legs]
        P["liftoff"] = [{k: self.cx(v) for k, v in t.liftoff_state.items()}
                        if t.leg.massless else {} for t in me.legs]
        return P

    def _kkt(self, c, velocity_rows: bool):
        """KKT matrix for contact flags c; massless legs' inertia rows replaced when in flight.

        velocity_rows=False: flight-law rows (for accelerations).
        velocity_rows=True: identity rows (a swing leg's velocity is unchanged by an impact).
        """
        P, n, L = self.parts, self.model.nq, len(self.model.legs)
        M = P["M"]
        on = [[c[i] * (1.0 if r in self.rows[i] else 0.0) for r in (0, 1)] for i in range(L)]
        Cd = [ca.diag(ca.SX(on[i])) for i in range(L)]
        JT = ca.horzcat(*[ca.mtimes(P["J"][i].T, Cd[i]) for i in range(L)])
        top = ca.horzcat(M, -JT)
        bot = ca.horzcat(ca.vertcat(*[ca.mtimes(Cd[i], P["J"][i]) for i in range(L)]),
                         ca.diag(ca.vertcat(*[ca.vertcat(1 - on[i][0], 1 - on[i][1])
                                              for i in range(L)])))
        A = ca.vertcat(top, bot)
        rows = []
        for i, fl in enumerate(P["flight"]):
            if fl is None:
                continue
            R, r, (ia, il) = fl
            for k, idx in enumerate((ia, il)):
                if velocity_rows:
                    new = ca.SX(1, n + 2 * L)
                    new[idx] = 1
                    rhs_new = None
                else:
                    new = ca.horzcat(R[k, :], ca.SX(1, 2 * L))
                    rhs_new = r[k]
                A[idx, :] = c[i] * A[idx, :] + (1 - c[i]) * new
                rows.append((idx, i, rhs_new))
        return A, rows

    def _accelerations(self, c: list[float]):
        """(qdd, lambda) of contact set c from M qdd - J_c^T lambda = f, J_c qdd = -Jdot_c qd
        with f = -(b + dU_e/dq + d).

        Without massless legs M is symmetric positive definite: qdd = M^-1 (f + J_c^T lambda)
        and (J_c M^-1 J_c^T) lambda = -Jdot_c qd - J_c M^-1 f, with M^-1 applied through a
        symbolic LDL^T factorisation (measured: half the operations of a QR of the whole KKT
        matrix, 2.4x fewer in the Jacobian). Massless legs make M singular (their coordinates
        carry no inertia; in flight their rows hold a flight law): the KKT system is solved by
        CasADi's symbolic QR.
        """
        P, mdl = self.parts, self.model
        n, L = mdl.nq, len(mdl.legs)
        f = -(P["b"] + P["dUe"] + P["d"])
        if any(fl is not None for fl in P["flight"]):
            A, rows = self._kkt(c, velocity_rows=False)
            rhs = ca.vertcat(f, ca.vertcat(*[-c[i] * P["Jdqd"][i] for i in range(L)]))
            for idx, i, r in rows:
                rhs[idx] = c[i] * rhs[idx] + (1 - c[i]) * r
            z = ca.solve(A, rhs)
            return z[:n], z[n:]
        m_solve = self._m_solve
        a0 = m_solve(f)
        lam = ca.SX(2 * L, 1)
        on = [(i, r) for i in range(L) if c[i] for r in self.rows[i]]   # constrained rows
        if not on:
            return a0, lam
        Jc = ca.vertcat(*[P["J"][i][r, :] for i, r in on])
        MiJT = m_solve(Jc.T)
        lam_c = ca.solve(ca.mtimes(Jc, MiJT),
                         -ca.vertcat(*[P["Jdqd"][i][r] for i, r in on]) - ca.mtimes(Jc, a0))
        for k, (i, r) in enumerate(on):
            lam[2 * i + r] = lam_c[k]
        return a0 + ca.mtimes(MiJT, lam_c), lam

    @cached_property
    def _m_solve(self):
        """B -> M^-1 B through a symbolic LDL^T of M (M symmetric positive definite)."""
        n = self.model.nq
        D, LT, perm = ca.ldl(self.parts["M"], True)
        Lu = ca.SX.eye(n) + LT.T                       # M[perm, perm] = Lu diag(D) Lu^T

        def m_solve(B):
            Y = ca.solve(Lu, B[perm, :])               # triangular solves
            Y = ca.solve(Lu.T, Y / ca.repmat(D, 1, B.shape[1]))
            X = ca.SX(B.shape[0], B.shape[1])
            X[perm, :] = Y
            return X

        return m_solve

    def _impact_velocity(self, c: list[float]):
        """qd+ of a plastic impact into contact set c: M (qd+ - qd-) = J_c^T Lambda, J_c qd+ = 0
        (J_c: the rows a contact constrains, contact_rows).
        Without massless legs through the LDL^T of M: qd+ = qd- - M^-1 J_c^T (J_c M^-1 J_c^T)^-1
        J_c qd- (a fraction of the code of a QR of the whole KKT matrix); with massless legs
        (their rows hold identities: a swing leg's velocity is unchanged) by CasADi's QR."""
        P, mdl = self.parts, self.model
        n, L = mdl.nq, len(mdl.legs)
        qd = self.x[n:]
        if any(fl is not None for fl in P["flight"]):
            Av, _ = self._kkt(c, velocity_rows=True)
            rhs_v = ca.vertcat(ca.mtimes(Av[:n, :n], qd), ca.SX(2 * L, 1))
            return ca.solve(Av, rhs_v)[:n]
        on = [(i, r) for i in range(L) if c[i] for r in self.rows[i]]   # constrained rows
        if not on:
            return qd
        Jc = ca.vertcat(*[P["J"][i][r, :] for i, r in on])
        MiJT = self._m_solve(Jc.T)
        lam = ca.solve(ca.mtimes(Jc, MiJT), ca.mtimes(Jc, qd))
        return qd - ca.mtimes(MiJT, lam)

    def _mode_functions(self, c: list[float]) -> dict[str, ca.Function]:
        mdl = self.model
        n, L = mdl.nq, len(mdl.legs)
        x, p, s = self.x, self.p, self.s
        qd = x[n:]
        bits = mode_bits(c)
        qdd, lam = self._accelerations(c)
        xdot = ca.vertcat(qd, qdd)
        F = {f"dynamics_{bits}": ca.Function(f"dynamics_{bits}", [x, p, s],
                                             [xdot], ["x", "p", "s"], ["xdot"]),
             f"dfdx_{bits}": ca.Function(f"dfdx_{bits}", [x, p, s], [ca.jacobian(xdot, x)],
                                         ["x", "p", "s"], ["dfdx"]),
             f"contact_force_{bits}": ca.Function(f"contact_force_{bits}", [x, p, s], [lam],
                                                  ["x", "p", "s"], ["lam"])}
        qd_plus = self._impact_velocity(c)
        F[f"impact_{bits}"] = ca.Function(f"impact_{bits}", [x, p],
                                          [ca.vertcat(x[:n], qd_plus)], ["x", "p"], ["xplus"])
        return F

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        import itertools

        P, mdl = self.parts, self.model
        n, L = mdl.nq, len(mdl.legs)
        x, p, s, m = self.x, self.p, self.s, self.m
        qd = x[n:]
        F = {}
        for c in itertools.product((0.0, 1.0), repeat=L):
            F.update(self._mode_functions(list(c)))
        xp = ca.SX(x)
        for i, states in enumerate(P["liftoff"]):
            for k, v in states.items():
                xp[k] = m[i] * v + (1 - m[i]) * xp[k]
        F["liftoff"] = ca.Function("liftoff", [x, p, m], [xp], ["x", "p", "m"], ["xplus"])
        legs = []
        for i in range(L):
            foot = P["foot"][i]
            footd = ca.mtimes(P["J"][i], qd)
            fields = {"foot_x": foot[0], "foot_y": foot[1], "foot_dx": footd[0],
                      "foot_dy": footd[1], "length": P["length"][i],
                      "length_rate": P["rate"][i], "angle": P["angle"][i]}
            legs += [fields[f] for f in LEG_FIELDS]
        F["legs"] = ca.Function("legs", [x, p], [ca.vertcat(*legs)], ["x", "p"], ["legs"])
        me = self.mech
        F["energy"] = ca.Function("energy", [x, p, s],
                                  [ca.vertcat(self.cx(me.kinetic), self.cx(me.gravitational),
                                              self.cx(me.elastic))],
                                  ["x", "p", "s"], ["energy"])
        F["damping_power"] = ca.Function("damping_power", [x, p],
                                         [ca.dot(P["d"], qd)], ["x", "p"], ["power"])
        powers = []
        for d in mdl.dampers:
            rate = sum(sp.diff(d.coordinate, q) * v for q, v in zip(mdl.q, mdl.qd))
            powers.append(self.cx(d.coefficient * rate ** 2))
        for t in mdl.torques:        # the power a joint torque puts in: tau ds/dt
            rate = sum(sp.diff(t.coordinate, q) * v for q, v in zip(mdl.q, mdl.qd))
            powers.append(self.cx(t.value * rate))
        F["damper_powers"] = ca.Function("damper_powers", [x, p],
                                         [ca.vertcat(*powers) if powers else ca.SX(0, 1)],
                                         ["x", "p"], ["powers"])
        mass = sum((pm.mass for pm in mdl.point_masses), sp.Integer(0)) + \
            sum((b.mass for b in mdl.rigid_bodies), sp.Integer(0))
        F["constants"] = ca.Function("constants", [p], [ca.vertcat(self.cx(mass),
                                                                    self.cx(mdl.gravity))],
                                     ["p"], ["mass_gravity"])
        return F

    def mode(self, name: str, c) -> ca.Function:
        return self.functions[f"{name}_{mode_bits(c)}"]
