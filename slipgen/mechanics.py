"""Equations of motion from a template's Lagrangian, in sympy.

    M(q) qdd + b(q, qd) = -dUe/dq^T - d(qd) + sum_c J_c^T lambda_c          (thesis 3.2)
    b = C(q, qd) qd + dUg/dq^T        (bias on the left; MODELS.md conventions)

with T = sum 1/2 m |r_i'|^2 + 1/2 I w^2, M = d^2 T / dqd^2, C qd = d(M qd)/dq qd - dT/dq,
Ug = sum m g y_i, Ue = sum k/2 (s(q) - rest)^2 and d = dD/dqd - Q for D = sum b/2 (ds/dt)^2
and the joint torques' generalized force Q = sum tau ds/dq^T.
For each leg: foot position p(q), J = dp/dq, Jd qd = d(J qd)/dq qd.

Massless legs add, for flight, the two rows that replace their (empty) inertia rows:
the virtual-foot swing law  e_t.(J qdd + Jd qd) = -w^2 l (a - a0) - g e_t.e_y  and the held
length ldd = 0 (or add = 0 and ldd = 0 for a fixed angle of attack). Energies are kinetic,
gravitational and elastic; only `Model` declarations enter here.
"""
from __future__ import annotations

import dataclasses
from functools import cached_property

import sympy as sp

from .model import Leg, Model, SwingFixed, SwingSpring
from .modelinfo import template


def _tidy(e: sp.Expr) -> sp.Expr:
    """Simplify small expressions for readable output; only expand large ones (sympy's
    simplify is slow on the pantograph's terms and CasADi shares subexpressions anyway)."""
    e = sp.expand(e)
    return sp.simplify(e) if sp.count_ops(e) < 60 else e


@dataclasses.dataclass
class LegTerms:
    """Symbolic terms of one leg."""

    leg: Leg
    foot: sp.Matrix          # 2x1 foot position
    J: sp.Matrix             # 2xn contact Jacobian
    Jdqd: sp.Matrix          # 2x1 Jd * qd
    length: sp.Expr
    length_rate: sp.Expr     # d(length)/dt = dl/dq qd
    angle: sp.Expr
    flight_rows: sp.Matrix | None = None   # 2xn coefficient rows (massless legs in flight)
    flight_rhs: sp.Matrix | None = None    # 2x1 right-hand sides
    flight_coords: tuple[int, int] | None = None  # indices of (angle, length) coordinates
    liftoff_state: dict[int, sp.Expr] | None = None  # state index -> value set at liftoff


class Mechanics:
    """All symbolic terms of a model. Heavy terms are computed on first use and cached."""

    def __init__(self, model: Model):
        model = template(model)
        self.model = model
        self.q = sp.Matrix(model.q)
        self.qd = sp.Matrix(model.qd)
        self.p = [sp.Symbol(n, real=True) for n in model.param_names]
        self.thrust = [leg.thrust for leg in model.legs]
        self.g = model.gravity

    # -- energies -------------------------------------------------------------------------------
    def _velocity(self, expr: sp.Expr) -> sp.Expr:
        return sum(sp.diff(expr, qi) * qdi for qi, qdi in zip(self.q, self.qd))

    @cached_property
    def kinetic(self) -> sp.Expr:
        T = sp.Integer(0)
        for m in self.model.point_masses:
            vx, vy = (self._velocity(e) for e in m.position)
            T += m.mass * (vx ** 2 + vy ** 2) / 2
        for b in self.model.rigid_bodies:
            vx, vy = (self._velocity(e) for e in b.position)
            w = self._velocity(b.angle)
            T += b.mass * (vx ** 2 + vy ** 2) / 2 + b.inertia * w ** 2 / 2
        return sp.expand(T)

    @cached_property
    def gravitational(self) -> sp.Expr:
        U = sp.Integer(0)
        for m in self.model.point_masses:
            U += m.mass * self.g * m.position[1]
        for b in self.model.rigid_bodies:
            U += b.mass * self.g * b.position[1]
        return U

    @cached_property
    def elastic(self) -> sp.Expr:
        return sum((s.stiffness * (s.coordinate - s.rest) ** 2 / 2 for s in self.model.springs),
                   sp.Integer(0))

    @cached_property
    def rayleigh(self) -> sp.Expr:
        return sum((d.coefficient * self._velocity(d.coordinate) ** 2 / 2
                    for d in self.model.dampers), sp.Integer(0))

    # -- equations of motion --------------------------------------------------------------------
    @cached_property
    def M(self) -> sp.Matrix:
        return sp.hessian(self.kinetic, list(self.qd)).applyfunc(_tidy)

    @cached_property
    def b(self) -> sp.Matrix:
        """b = d(M qd)/dq qd - dT/dq + dUg/dq (Coriolis, centrifugal and gravity)."""
        Mqd = self.M * self.qd
        cor = Mqd.jacobian(self.q) * self.qd - sp.Matrix([self.kinetic]).jacobian(self.q).T
        grav = sp.Matrix([self.gravitational]).jacobian(self.q).T
        return (cor + grav).applyfunc(_tidy)

    @cached_property
    def dUe(self) -> sp.Matrix:
        return sp.Matrix([self.elastic]).jacobian(self.q).T

    @cached_property
    def dissipation(self) -> sp.Matrix:
        """dD/dqd of the dampers alone."""
        return sp.Matrix([self.rayleigh]).jacobian(self.qd).T

    @cached_property
    def actuation(self) -> sp.Matrix:
        """Generalized force of the joint torques, Q = sum tau ds/dq^T."""
        Q = sp.zeros(len(self.model.q), 1)
        for t in self.model.torques:
            Q += t.value * sp.Matrix([t.coordinate]).jacobian(self.q).T
        return Q

    @cached_property
    def damping(self) -> sp.Matrix:
        """d = dD/dqd - Q: the non-conservative generalized force on the left (dampers minus
        joint torques); d . qd is the power leaving the model through them."""
        if not self.model.torques:
            return self.dissipation
        return (self.dissipation - self.actuation).applyfunc(_tidy)

    def _jd_qd(self, J: sp.Matrix) -> sp.Matrix:
        return (J * self.qd).jacobian(self.q) * self.qd

    @cached_property
    def legs(self) -> list[LegTerms]:
        out = []
        for leg in self.model.legs:
            foot = sp.Matrix(leg.foot)
            J = foot.jacobian(self.q)
            terms = LegTerms(leg, foot, J, self._jd_qd(J).applyfunc(_tidy), leg.length,
                             self._velocity(leg.length), leg.angle)
            if leg.massless:
                self._massless_flight(terms)
            out.append(terms)
        return out

    def _massless_flight(self, t: LegTerms) -> None:
        leg = t.leg
        ia, il = self.model.q.index(leg.angle), self.model.q.index(leg.length)
        n = self.model.nq
        t.flight_coords = (ia, il)
        length_row = sp.zeros(1, n)
        length_row[il] = 1
        nx = self.model.nq
        if isinstance(leg.swing, SwingSpring):
            # Euler-Lagrange row (angle) of a virtual foot of unit mass with polar stiffness
            # w^2 l^2: l^2 add + l e_t.(hip'' ) + 2 l ld ad + g l sin(a) + w^2 l^2 (a - a0) = 0,
            # divided by l, derived from its Lagrangian rather than typed.
            vx, vy = (self._velocity(e) for e in leg.foot)
            L = (vx ** 2 + vy ** 2) / 2 - self.g * leg.foot[1] \
                - leg.swing.omega_sq * leg.length ** 2 * (leg.angle - leg.swing.rest_angle) ** 2 / 2
            a, ad = leg.angle, self.qd[ia]
            dL_dad = sp.diff(L, ad)
            # d/dt (dL/dad) = sum_j d(dL/dad)/dq_j qd_j + d(dL/dad)/dqd_j qdd_j
            coeff = sp.Matrix([[sp.diff(dL_dad, v) for v in self.qd]])
            rest = self._velocity(dL_dad) - sp.diff(L, a)
            # the polar spring acts on the angle only; its l-dependence is not a force on l
            rows = sp.Matrix.vstack(coeff / leg.length, length_row)
            rhs = sp.Matrix([-rest / leg.length, 0])
            t.liftoff_state = {il: leg.flight_length, nx + il: sp.Integer(0)}
        elif isinstance(leg.swing, SwingFixed):
            angle_row = sp.zeros(1, n)
            angle_row[ia] = 1
            rows = sp.Matrix.vstack(angle_row, length_row)
            rhs = sp.Matrix([0, 0])
            t.liftoff_state = {ia: leg.swing.angle, il: leg.flight_length,
                               nx + ia: sp.Integer(0), nx + il: sp.Integer(0)}
        else:
            raise ValueError(f"massless leg {leg.name} needs a swing law")
        t.flight_rows = rows.applyfunc(_tidy)
        t.flight_rhs = rhs.applyfunc(_tidy)

    # -- derived diagnostics --------------------------------------------------------------------
    def contact_forces_expr(self, legs: list[int]) -> sp.Matrix:
        """lambda for a contact set by the thesis formula (3.10), symbolic (for `show` and tests).

        lambda = -(J M^-1 J^T)^-1 (Jd qd - J M^-1 (b + dUe + d)). Only valid for massive feet;
        the generated code solves the KKT system numerically instead.
        """
        J = sp.Matrix.vstack(*[self.legs[i].J for i in legs])
        Jdqd = sp.Matrix.vstack(*[self.legs[i].Jdqd for i in legs])
        Minv = self.M.inv()
        A = J * Minv * J.T
        return -A.inv() * (Jdqd - J * Minv * (self.b + self.dUe + self.damping))
