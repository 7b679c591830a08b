"""The model-authoring API: what a template file under models/ writes against.

A template declares generalized coordinates q, named parameters and controls, point masses and
rigid bodies (positions as sympy expressions of q), springs and dampers on expressions of q, and
legs (a contact point with a task-space length and angle). Everything downstream (mechanics,
code generation, hybrid patterns, shooting) is derived from this declaration.

Two kinds of legs exist:

* a leg with a massive foot (the foot is a point mass of the Lagrangian), pinned in stance by a
  holonomic contact constraint;
* a massless leg (extended SLIP, MODELS.md items 2/3): its angle and length coordinates carry no
  mass. In stance the pinned foot fixes them kinematically; in flight the length is held at a
  rest value and the angle either obeys a swing law (a vanishing virtual foot mass with swing
  frequency w, add = -w^2 (a - a0) - e_t . a_hip / l) or is held fixed (Blickhan's SLIP).
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import re
import sys
from functools import cached_property
from pathlib import Path
from typing import ClassVar, Sequence

import sympy as sp

from .errors import ModelError
from .modelinfo import (LEG_FIELDS, LENGTH_SCALE, NumericModel, Parameter, Symmetry,  # noqa: F401
                        leg_index)

NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


@dataclasses.dataclass(frozen=True)
class PointMass:
    name: str
    mass: sp.Expr
    position: tuple[sp.Expr, sp.Expr]


@dataclasses.dataclass(frozen=True)
class RigidBody:
    """Planar rigid body: mass, inertia about its centre of mass, CoM position, absolute angle."""

    name: str
    mass: sp.Expr
    inertia: sp.Expr
    position: tuple[sp.Expr, sp.Expr]
    angle: sp.Expr


@dataclasses.dataclass(frozen=True)
class Spring:
    """Linear spring, U = k/2 (s(q) - rest)^2; rest may contain controls and thrust switches."""

    name: str
    stiffness: sp.Expr
    coordinate: sp.Expr
    rest: sp.Expr


@dataclasses.dataclass(frozen=True)
class Damper:
    """Linear viscous damper, Rayleigh D = b/2 (ds/dt)^2, generalized force d = dD/dqd."""

    name: str
    coefficient: sp.Expr
    coordinate: sp.Expr


@dataclasses.dataclass(frozen=True)
class Torque:
    """A joint torque tau(p, u) acting on the angle s(q) (e.g. a hip between trunk and leg):
    generalized force Q = tau ds/dq^T, power tau ds/dt. tau may contain controls."""

    name: str
    value: sp.Expr
    coordinate: sp.Expr


@dataclasses.dataclass(frozen=True)
class SwingSpring:
    """Flight law of a massless leg: a virtual foot of vanishing mass, polar frequency w."""

    kind: ClassVar[str] = "spring"      # modelinfo.swing_kind

    omega_sq: sp.Expr
    rest_angle: sp.Expr


@dataclasses.dataclass(frozen=True)
class SwingFixed:
    """Flight law of Blickhan's SLIP: the leg is put at a fixed angle at liftoff and held."""

    kind: ClassVar[str] = "fixed"

    angle: sp.Expr


@dataclasses.dataclass(frozen=True)
class Leg:
    """A leg: a contact point (foot) with task-space length and angle (for guards and plots).

    `thrust` is the 0/1 switch symbol that a mode sets while this leg is in its thrust phase;
    model files use it in spring rest values, e.g. rest = l_0 + leg.thrust * l_thrust.
    """

    name: str
    foot: tuple[sp.Expr, sp.Expr]
    hip: tuple[sp.Expr, sp.Expr]
    length: sp.Expr
    angle: sp.Expr
    thrust: sp.Symbol
    massless: bool = False
    swing: SwingSpring | SwingFixed | None = None
    flight_length: sp.Expr | None = None


class Template:
    """Collects a template's declarations; `finish()` validates and returns a `Model`."""

    def __init__(self, name: str, summary: str):
        if not NAME_RE.match(name):
            raise ModelError(f"model name {name!r} is not an identifier")
        self.name = name
        self.summary = summary
        self.t = sp.Symbol("t", real=True)
        self._q: list[sp.Symbol] = []
        self._qd: list[sp.Symbol] = []
        self.params: list[Parameter] = []
        self.point_masses: list[PointMass] = []
        self.rigid_bodies: list[RigidBody] = []
        self.springs: list[Spring] = []
        self.dampers: list[Damper] = []
        self.legs: list[Leg] = []
        self.torques: list[Torque] = []
        self.symmetries: dict[str, tuple[dict, dict]] = {}
        self.gravity: sp.Expr | None = None
        self.vertical: sp.Symbol | None = None
        self.forward: sp.Symbol | None = None
        self.gaits: dict[str, dict] = {}
        self.swing_through = True
        self.swing_through_massive = False

    def swing_through_ground(self, allowed: bool, massive_feet: bool = False) -> None:
        """Whether a swing foot may pass below the ground (only the pattern's scheduled
        touchdown counts: its guard crossed from above, after a minimum swing time). Default:
        the foot of a massless leg of fixed flight length may (Gan et al.; the leg cannot be
        shortened to clear the ground), a massive foot may not (its first crossing is its
        touchdown). massive_feet=True lets the massive feet of a model with more than one leg
        swing through as well, as the thesis's biped (section 3.3.5, Fig. 3.6: its swing length
        is set by the leg's spring, and the swing through the ground "must not be detected as
        a touchdown"); a one-leg model keeps the strict rule."""
        self.swing_through = bool(allowed)
        self.swing_through_massive = bool(allowed and massive_feet)

    # -- declarations -------------------------------------------------------------------------
    def coordinates(self, names: str) -> tuple[sp.Symbol, ...]:
        """Declare generalized coordinates; velocities are named d<name> (x -> dx). Declare
        which is vertical (and horizontal) with `roles`; coordinates named y and x take those
        roles when none is declared."""
        out = []
        for n in names.split():
            self._check_new(n)
            s = sp.Symbol(n, real=True)
            self._q.append(s)
            self._qd.append(sp.Symbol("d" + n, real=True))
            out.append(s)
        return tuple(out)

    def roles(self, vertical: sp.Symbol, horizontal: sp.Symbol | None = None) -> None:
        """The body's vertical coordinate (the apex section is d(vertical)/dt = 0) and, if the
        model moves horizontally, its horizontal one (left out of the section: a translation).
        Both must translate every mass rigidly (checked when the model is finished)."""
        self.vertical = vertical
        self.forward = horizontal
        self._roles_declared = True

    def torque(self, name: str, value, coordinate) -> None:
        """A joint torque `value` (parameters and controls) on the angle `coordinate` (an
        expression of q, e.g. alpha - phi for a hip between trunk and leg)."""
        self._check_element("torque", name, [*self.dampers, *self.torques])
        self.torques.append(Torque(name, sp.sympify(value), sp.sympify(coordinate)))

    def servo(self, name: str, stiffness, damping, coordinate, target) -> None:
        """A position servo: a spring of `stiffness` pulling `coordinate` toward `target` (a
        control or parameter) and a damper `damping` on it."""
        self.spring(name, stiffness, coordinate, rest=target)
        self.damper(name + "_damping", damping, coordinate)

    def symmetry(self, name: str, legs: dict[str, str], states: dict) -> None:
        """Declare a symmetry usable as 'swap' or 'tied' in patterns: legs exchanged in pairs
        (legs={"F": "H"}) and coordinates mapped to signed coordinates (states={alpha_F:
        -alpha_H, alpha_H: -alpha_F, phi: -phi, x: -x}); unnamed coordinates are kept. The
        velocities follow. The map must be an involution that leaves the model unchanged."""
        self.symmetries[name] = (dict(legs), dict(states))

    def parameter(self, name: str, default: float, unit: str, doc: str,
                  lower: float | None = 0.0, upper: float | None = None) -> sp.Symbol:
        """Declare a named parameter with a default, a unit and a one-line meaning.

        `lower` defaults to 0: physical constants are non-negative unless declared otherwise.
        """
        self._check_new(name)
        p = Parameter(name, float(default), unit, doc, "parameter", lower, upper)
        self.params.append(p)
        return p.symbol

    def control(self, name: str, default: float, unit: str, doc: str) -> sp.Symbol:
        """Declare a control input (e.g. l_thrust); controls are unknowns when solving gaits."""
        self._check_new(name)
        p = Parameter(name, float(default), unit, doc, "control", None, None)
        self.params.append(p)
        return p.symbol

    def set_gravity(self, g: sp.Expr) -> None:
        self.gravity = sp.sympify(g)

    def point_mass(self, name: str, mass, position: Sequence) -> tuple[sp.Expr, sp.Expr]:
        self._check_element("mass", name, [*self.point_masses, *self.rigid_bodies])
        pos = (sp.sympify(position[0]), sp.sympify(position[1]))
        self.point_masses.append(PointMass(name, sp.sympify(mass), pos))
        return pos

    def rigid_body(self, name: str, mass, inertia, position: Sequence, angle) -> None:
        self._check_element("body", name, [*self.point_masses, *self.rigid_bodies])
        pos = (sp.sympify(position[0]), sp.sympify(position[1]))
        self.rigid_bodies.append(RigidBody(name, sp.sympify(mass), sp.sympify(inertia), pos,
                                           sp.sympify(angle)))

    def spring(self, name: str, stiffness, coordinate, rest) -> None:
        self._check_element("spring", name, self.springs)
        self.springs.append(Spring(name, sp.sympify(stiffness), sp.sympify(coordinate),
                                   sp.sympify(rest)))

    def damper(self, name: str, coefficient, coordinate) -> None:
        self._check_element("damper", name, [*self.dampers, *self.torques])
        self.dampers.append(Damper(name, sp.sympify(coefficient), sp.sympify(coordinate)))

    def leg(self, name: str, foot: Sequence, hip: Sequence, length=None, angle=None) -> Leg:
        """Declare a leg with a massive foot at `foot` (declare the foot's point mass too)."""
        foot = (sp.sympify(foot[0]), sp.sympify(foot[1]))
        hip = (sp.sympify(hip[0]), sp.sympify(hip[1]))
        rel = (foot[0] - hip[0], foot[1] - hip[1])
        if length is None:
            length = sp.sqrt(rel[0] ** 2 + rel[1] ** 2)
        if angle is None:
            angle = sp.atan2(rel[0], -rel[1])
        leg = Leg(name, foot, hip, sp.sympify(length), sp.sympify(angle),
                  sp.Symbol(f"thrust_{name}", real=True))
        self._add_leg(leg)
        return leg

    def massless_leg(self, name: str, hip: Sequence, angle: sp.Symbol, length: sp.Symbol,
                     flight_length, swing: SwingSpring | SwingFixed) -> Leg:
        """Declare a massless leg on coordinates (angle, length); foot = hip + l (sin a, -cos a)."""
        for c in (angle, length):
            if c not in self._q:
                raise ModelError(f"massless leg {name!r}: {c} must be a declared coordinate")
        hip = (sp.sympify(hip[0]), sp.sympify(hip[1]))
        foot = (hip[0] + length * sp.sin(angle), hip[1] - length * sp.cos(angle))
        leg = Leg(name, foot, hip, length, angle, sp.Symbol(f"thrust_{name}", real=True),
                  massless=True, swing=swing, flight_length=sp.sympify(flight_length))
        self._add_leg(leg)
        return leg

    def gait(self, name: str, pattern: str, seed: dict | None = None, summary: str = "",
             **options) -> None:
        """Register a gait: a pattern ('hop', 'single_stance' or 'events:...', see hybrid.py)
        and optionally a seed (without one, `slipgen seed` finds orbits, `solve --apex` or
        `--seed` starts from a state).

        seed: {"apex": {state: value}, "controls": {...}, "fix": {...}}
        """
        if name in self.gaits:
            raise ModelError(f"gait {name!r} declared twice")
        if not isinstance(pattern, str) or not (pattern in ("hop", "single_stance") or
                                                pattern.startswith("events:")):
            raise ModelError(f"gait {name!r}: unknown pattern {pattern!r}: 'hop', "
                             "'single_stance' or an event list 'events:...'")
        self.gaits[name] = dict(pattern=pattern, seed=seed, summary=summary, options=options)

    # -- helpers --------------------------------------------------------------------------------
    def _check_new(self, name: str) -> None:
        if not NAME_RE.match(name):
            raise ModelError(f"{name!r} is not a valid name")
        taken = self._taken()
        if name in taken or ("d" + name) in taken:
            raise ModelError(f"name {name!r} is declared twice")
        thrusts = {str(l.thrust): l.name for l in self.legs}
        if name in thrusts:
            raise ModelError(f"name {name!r} is reserved: it is leg {thrusts[name]}'s thrust "
                             "switch (0 or 1)")

    def _taken(self) -> set[str]:
        """The symbol names declared: coordinates, their rates, parameters and controls."""
        return {str(s) for s in self._q + self._qd} | {p.name for p in self.params}

    @staticmethod
    def _check_element(kind: str, name: str, existing) -> None:
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise ModelError(f"{kind} name {name!r} is not a valid name")
        if any(e.name == name for e in existing):
            raise ModelError(f"{kind} {name!r} declared twice (its energy or power would be "
                             "reported under one name)")

    def _add_leg(self, leg: Leg) -> None:
        if any(l.name == leg.name for l in self.legs):
            raise ModelError(f"leg {leg.name!r} declared twice")
        if str(leg.thrust) in self._taken():
            raise ModelError(f"name '{leg.thrust}' is reserved: it is leg {leg.name}'s thrust "
                             "switch (0 or 1)")
        self.legs.append(leg)

    def finish(self, source: str = "") -> "Model":
        return Model(self, source)


class Model(NumericModel):
    """A validated template: symbols, parameters and elements, ready for mechanics/codegen."""

    def __init__(self, tpl: Template, source: str):
        self.name = tpl.name
        self.summary = tpl.summary
        self.doc = ""
        self.q = list(tpl._q)
        self.qd = list(tpl._qd)
        self.params = list(tpl.params)
        self.point_masses = list(tpl.point_masses)
        self.rigid_bodies = list(tpl.rigid_bodies)
        self.springs = list(tpl.springs)
        self.dampers = list(tpl.dampers)
        self.legs = list(tpl.legs)
        self.torques = list(tpl.torques)
        self._declared_symmetries = dict(tpl.symmetries)
        self.gaits = dict(tpl.gaits)
        self.source = source
        self.source_path: Path | None = None
        if tpl.gravity is None:
            raise ModelError(f"model {self.name}: no gravity declared (set_gravity)")
        self.gravity = tpl.gravity
        if not getattr(tpl, "_roles_declared", False):
            names = {str(c): c for c in tpl._q}
            tpl.vertical, tpl.forward = names.get("y"), names.get("x")
        self.vertical = tpl.vertical
        self.forward = tpl.forward
        self.swing_through = getattr(tpl, "swing_through", True)
        self.swing_through_massive = getattr(tpl, "swing_through_massive", False)
        self._validate()
        self._validate_roles()

    # -- names (the rest in modelinfo.NumericModel) -------------------------------------------
    def role(self, role: str) -> str | None:
        """The state named by its role: 'forward' / 'vertical' (the body's horizontal and
        vertical coordinates), 'forward_rate' / 'vertical_rate' (their velocities); None when
        the model has no such coordinate."""
        base, _, rate = role.partition("_")
        if base not in ("forward", "vertical") or rate not in ("", "rate"):
            raise ValueError(f"unknown role {role!r}")
        c = self.forward if base == "forward" else self.vertical
        if c is None:
            return None
        return self.state_names[self.q.index(c) + (self.nq if rate else 0)]

    def contact_rows(self, leg: "Leg") -> list[int]:
        """The directions (0 horizontal, 1 vertical) in which a pinned foot of this leg is
        constrained: those its position depends on (a model without a horizontal coordinate
        has feet that cannot move sideways, so no horizontal contact force)."""
        return [r for r in (0, 1) if any(sp.diff(leg.foot[r], q) != 0 for q in self.q)]

    @cached_property
    def flight_springs(self) -> list[str]:
        """Springs whose energy a massless leg's flight does not carry: any spring on its
        coordinates (angle, length) but one on its length alone resting at its flight length
        (zero at liftoff, where its force vanishes, and held at zero in flight). The flight
        sets those coordinates by the leg's swing law, not by the Lagrangian, so such a
        spring's energy changes without work: energy is no first integral."""
        out = []
        thrust_off = {l.thrust: 0 for l in self.legs}
        for s in self.springs:
            syms = sp.sympify(s.coordinate).free_symbols
            for leg in self.legs:
                if not leg.massless or not syms & {leg.angle, leg.length}:
                    continue
                at_rest = sp.sympify(s.coordinate) == leg.length and sp.simplify(
                    sp.sympify(s.rest).subs(thrust_off) - leg.flight_length) == 0
                if not at_rest:
                    out.append(s.name)
                    break
        return out

    @property
    def thrust_legs(self) -> list[str]:
        """Legs whose thrust switch appears in a spring's rest value (they have Thrust events)."""
        used = set()
        for s in self.springs:
            used |= s.rest.free_symbols
        return [l.name for l in self.legs if l.thrust in used]

    @property
    def hash(self) -> str:
        return hashlib.sha256(self.source.encode()).hexdigest()[:16]

    def leg_symmetry(self) -> Symmetry:
        """The symmetry 'swap' and 'tied' patterns use: the one declared with
        Template.symmetry, else the exchange of legs R and L (coordinates *_R <-> *_L, no sign
        changes). Checked: an involution mapping every mass, spring, damper, torque and leg of
        the model onto one of the model's own."""
        cached = self.__dict__.get("_symmetry")
        if cached is not None:
            return cached
        if len(self._declared_symmetries) > 1:
            raise ModelError(f"model {self.name}: more than one symmetry declared")
        if self._declared_symmetries:
            name, (legs, states) = next(iter(self._declared_symmetries.items()))
            legs = {**legs, **{v: k for k, v in legs.items()}}
            cmap = {}
            for c, img in states.items():
                c, img = sp.sympify(c), sp.sympify(img)
                if c not in self.q:
                    raise ModelError(f"model {self.name}: symmetry {name}: {c} is not a "
                                     "coordinate")
                sign = -1.0 if img.could_extract_minus_sign() else 1.0
                base = -img if sign < 0 else img
                if base not in self.q:
                    raise ModelError(f"model {self.name}: symmetry {name}: {c} -> {img} is "
                                     "not a signed coordinate")
                cmap[c] = (base, sign)
        else:
            name = "R<->L"
            names = [str(c) for c in self.q]
            if not {"R", "L"} <= set(self.leg_names):
                raise ModelError(f"model {self.name}: patterns with 'swap' or 'tied' need a "
                                 f"symmetry: declare one with model.symmetry(...) (legs "
                                 f"{', '.join(self.leg_names)})")
            legs = {"R": "L", "L": "R"}
            cmap = {}
            for c, n in zip(self.q, names):
                n2 = n[:-2] + ("_L" if n.endswith("_R") else "_R") if n[-2:] in ("_R", "_L") \
                    else n
                if n2 not in names:
                    raise ModelError(f"model {self.name}: no partner coordinate {n2} for the "
                                     "leg swap")
                cmap[c] = (self.q[names.index(n2)], 1.0)
        perm, sign = [], []
        for c in self.q:
            base, sg = cmap.get(c, (c, 1.0))
            perm.append(self.q.index(base))
            sign.append(sg)
        perm = perm + [self.nq + i for i in perm]
        sign = sign + sign
        sym = Symmetry(name, tuple(perm), tuple(sign), legs)
        self._check_symmetry(sym)
        self.__dict__["_symmetry"] = sym
        return sym

    def _check_symmetry(self, sym: Symmetry) -> None:
        """S must be an involution, keep the vertical coordinate, and map the model onto
        itself: the kinetic, potential and Rayleigh functions and every torque's power are
        invariant, and each leg's foot height goes to its partner's."""
        from .errors import ModelError as E

        n = self.nq
        for i in range(2 * n):
            j = sym.perm[i]
            if sym.perm[j] != i or sym.sign[i] != sym.sign[j]:
                raise E(f"model {self.name}: symmetry {sym.name} is not an involution")
        for l in self.leg_names:
            if sym.leg(l) not in self.leg_names:
                raise E(f"model {self.name}: symmetry {sym.name}: unknown leg {sym.leg(l)}")
        if self.vertical is not None:
            iv = self.q.index(self.vertical)
            if sym.perm[iv] != iv or sym.sign[iv] < 0:
                raise E(f"model {self.name}: symmetry {sym.name} must keep the vertical "
                        f"coordinate {self.vertical}")
        sg = [1 if v > 0 else -1 for v in sym.sign]
        sub = {self.q[i]: sg[i] * self.q[sym.perm[i]] for i in range(n)}
        sub.update({self.qd[i]: sg[i] * self.qd[sym.perm[i]] for i in range(n)})
        by_name = {l.name: l for l in self.legs}
        sub.update({by_name[a].thrust: by_name[b].thrust for a, b in sym.legs.items()
                    if a in by_name and b in by_name})

        def rate(e):
            return sum(sp.diff(e, q) * qd for q, qd in zip(self.q, self.qd))

        T = sp.Integer(0)
        for m in self.point_masses:
            T += m.mass * (rate(m.position[0]) ** 2 + rate(m.position[1]) ** 2) / 2
        for b in self.rigid_bodies:
            T += b.mass * (rate(b.position[0]) ** 2 + rate(b.position[1]) ** 2) / 2 \
                + b.inertia * rate(b.angle) ** 2 / 2
        U = sum((m.mass * m.position[1] for m in self.point_masses), sp.Integer(0)) + \
            sum((b.mass * b.position[1] for b in self.rigid_bodies), sp.Integer(0))
        U = U * self.gravity + sum((s.stiffness * (s.coordinate - s.rest) ** 2 / 2
                                    for s in self.springs), sp.Integer(0))
        for l in self.legs:          # a massless leg's virtual foot (unit mass), swing spring
            if isinstance(l.swing, SwingSpring):
                U += l.swing.omega_sq * l.length ** 2 * (l.angle - l.swing.rest_angle) ** 2 / 2
                T += (rate(l.foot[0]) ** 2 + rate(l.foot[1]) ** 2) / 2
        D = sum((d.coefficient * rate(d.coordinate) ** 2 for d in self.dampers), sp.Integer(0))
        W = sum((t.value * rate(t.coordinate) for t in self.torques), sp.Integer(0))
        diffs = [(what, e.xreplace(sub) - e) for what, e in
                 (("kinetic energy", T), ("potential energy", U), ("Rayleigh function", D),
                  ("torque power", W))]
        for l in self.legs:       # the foot of leg l moved by S is the partner's foot
            partner = by_name[sym.leg(l.name)]
            diffs.append((f"foot height of leg {l.name}", l.foot[1].xreplace(sub) -
                          partner.foot[1]))
        for what, diff in diffs:
            if sp.simplify(sp.expand_trig(sp.expand(diff))) != 0:
                raise E(f"model {self.name}: symmetry {sym.name} does not leave the model's "
                        f"{what} unchanged")

    def _validate_roles(self) -> None:
        """The vertical coordinate must exist and lift every body, foot and hip rigidly
        (d r / d y = (0, 1), angles unchanged); the horizontal one, if any, must shift them
        (d r / d x = (1, 0)) and appear in no spring, damper or torque (a translation)."""
        if self.vertical is None:
            raise ModelError(f"model {self.name}: no vertical coordinate: declare it with "
                             f"model.roles(vertical=..., horizontal=...) (coordinates: "
                             f"{', '.join(map(str, self.q))})")
        for role, c in (("vertical", self.vertical), ("horizontal", self.forward)):
            if c is not None and c not in self.q:
                raise ModelError(f"model {self.name}: {role} role {c} is not a coordinate")
        if self.forward is not None and self.forward == self.vertical:
            raise ModelError(f"model {self.name}: one coordinate cannot be both vertical and "
                             "horizontal")
        points = [(f"mass {m.name}", m.position, None) for m in self.point_masses]
        points += [(f"body {b.name}", b.position, b.angle) for b in self.rigid_bodies]
        for l in self.legs:
            points += [(f"foot of leg {l.name}", l.foot, None),
                       (f"hip of leg {l.name}", l.hip, None)]
        for role, c, unit in (("vertical", self.vertical, (0, 1)),
                              ("horizontal", self.forward, (1, 0))):
            if c is None:
                continue
            for what, pos, angle in points:
                d = [sp.simplify(sp.diff(e, c) - u) for e, u in zip(pos, unit)]
                if angle is not None:
                    d.append(sp.simplify(sp.diff(angle, c)))
                if any(v != 0 for v in d):
                    raise ModelError(
                        f"model {self.name}: the {role} coordinate {c} does not translate the "
                        f"{what} rigidly (d position / d {c} must be {unit}): declare the "
                        f"body's coordinates with model.roles(vertical=..., horizontal=...)")
        if self.forward is not None:
            for kind, items in (("spring", self.springs), ("damper", self.dampers),
                                ("torque", self.torques)):
                for it in items:
                    exprs = [getattr(it, a) for a in ("coordinate", "rest", "stiffness",
                                                       "coefficient", "value") if hasattr(it, a)]
                    if any(self.forward in sp.sympify(e).free_symbols for e in exprs):
                        raise ModelError(f"model {self.name}: {kind} {it.name} depends on the "
                                         f"horizontal coordinate {self.forward}, which must be "
                                         "a translation")

    def _validate(self) -> None:
        if not self.q:
            raise ModelError(f"model {self.name}: no coordinates declared")
        if not self.point_masses and not self.rigid_bodies:
            raise ModelError(f"model {self.name}: no masses declared")
        if not self.legs:
            raise ModelError(f"model {self.name}: no legs declared")
        known = set(self.q) | {p.symbol for p in self.params} | {l.thrust for l in self.legs}
        known |= {sp.Symbol(p.name, real=True) for p in self.params}

        def check(expr, where):
            bad = {s for s in sp.sympify(expr).free_symbols if s not in known}
            if bad:
                names = ", ".join(sorted(map(str, bad)))
                raise ModelError(f"model {self.name}: {where} uses undeclared symbol(s) {names}")

        for m in self.point_masses:
            check(m.mass, f"mass {m.name}")
            for e in m.position:
                check(e, f"position of {m.name}")
        for b in self.rigid_bodies:
            for e in (b.mass, b.inertia, b.angle, *b.position):
                check(e, f"body {b.name}")
        for s in self.springs:
            for e in (s.stiffness, s.coordinate, s.rest):
                check(e, f"spring {s.name}")
        for d in self.dampers:
            for e in (d.coefficient, d.coordinate):
                check(e, f"damper {d.name}")
        for leg in self.legs:
            for e in (*leg.foot, *leg.hip, leg.length, leg.angle):
                check(e, f"leg {leg.name}")
        for t in self.torques:
            for e in (t.value, t.coordinate):
                check(e, f"torque {t.name}")
            if sp.sympify(t.value).free_symbols & set(self.q):
                raise ModelError(f"model {self.name}: torque {t.name} must depend on parameters "
                                 "and controls only (use a spring or servo for feedback)")
        self._validate_bodies()

    def _validate_bodies(self) -> None:
        """Masses and inertias positive at the parameters' defaults; every coordinate moves
        some mass or is a massless leg's (else its row of M is zero, no equation of motion: a
        leg's coordinates when its foot's mass is not declared); every leg's length depends on
        the coordinates."""
        defaults = {p.symbol: p.default for p in self.params}
        moved = set()
        for b in [*self.point_masses, *self.rigid_bodies]:
            for what in ("mass", "inertia"):
                e = getattr(b, what, None)
                if e is None:
                    continue
                v = sp.sympify(e).subs(defaults)
                if not (v.is_number and v.is_real and float(v) > 0):
                    shown = f"{float(v):g}" if v.is_number and v.is_real else str(v)
                    raise ModelError(f"model {self.name}: {what} of {b.name} is {shown} at the "
                                     "parameters' defaults (must be positive)")
            for e in (*b.position, getattr(b, "angle", 0)):
                moved |= sp.sympify(e).free_symbols
        for leg in self.legs:            # a massless leg's coordinates follow its swing law
            if leg.massless:
                moved |= {leg.angle, leg.length}
        idle = [str(c) for c in self.q if c not in moved]
        if idle:
            raise ModelError(f"model {self.name}: coordinate(s) {', '.join(idle)} move no mass "
                             "(they appear in no mass's position or body's angle): no equation "
                             "of motion")
        for leg in self.legs:
            if not sp.sympify(leg.length).free_symbols & set(self.q):
                raise ModelError(f"model {self.name}: the length of leg {leg.name} "
                                 f"({leg.length}) does not depend on the coordinates")


# -- loading ------------------------------------------------------------------------------------

from .modelinfo import available_models, builtin_models_dir, model_dirs  # noqa: E402,F401

_LOADED: dict[tuple[str, str], Model] = {}


def _sha(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def _local_modules(root: Path, before: set, module) -> dict[str, str]:
    """{file: sha256} of the modules under the model file's directory that it imported (new
    ones are dropped from sys.modules again, so the next load executes and records them)."""
    out = {}
    referenced = {id(v) for v in vars(module).values()}
    referenced |= {id(sys.modules.get(getattr(v, "__module__", None) or ""))
                   for v in vars(module).values()}
    for name, mod in list(sys.modules.items()):
        f = getattr(mod, "__file__", None)
        if not f or (name in before and id(mod) not in referenced):
            continue
        fp = Path(f).resolve()
        if root not in fp.parents:
            continue
        out[str(fp)] = _sha(fp)
        if name not in before:
            sys.modules.pop(name, None)
    return dict(sorted(out.items()))


def load_model_file(path: str | Path) -> Model:
    """Execute a template file and return its Model; errors name the file and the problem."""
    path = Path(path)
    try:
        source = path.read_text()
    except OSError as e:
        raise ModelError(f"cannot read model file {path}: {e.strerror}") from None
    key = (str(path.resolve()), hashlib.sha256(source.encode()).hexdigest())
    if key in _LOADED and all(_sha(Path(f)) == h for f, h in _LOADED[key].dependencies.items()):
        return _LOADED[key]
    mod_name = f"slipgen_model_{path.stem}_{key[1][:8]}"
    spec = importlib.util.spec_from_file_location(mod_name, path)
    module = importlib.util.module_from_spec(spec)
    root = path.resolve().parent
    before = set(sys.modules)
    sys.path.insert(0, str(root))           # a model file may import helpers beside it
    try:
        spec.loader.exec_module(module)
    except ModelError as e:
        raise ModelError(f"{path}: {e}") from None
    except Exception as e:  # a model file is user code: report where it failed, not a trace
        tb = e.__traceback__
        line = None
        while tb is not None:
            if tb.tb_frame.f_code.co_filename == str(path):
                line = tb.tb_lineno
            tb = tb.tb_next
        where = f"{path}:{line}" if line else str(path)
        raise ModelError(f"{where}: {type(e).__name__}: {e}") from None
    finally:
        sys.modules.pop(mod_name, None)
        if sys.path and sys.path[0] == str(root):
            del sys.path[0]
        dependencies = _local_modules(root, before, module)
    tpl = getattr(module, "model", None)
    if not isinstance(tpl, Template):
        raise ModelError(f"{path}: defines no `model = Template(...)`")
    if tpl.name != path.stem:
        raise ModelError(f"{path}: declares Template({tpl.name!r}); a model file is named after "
                         f"its model (models are found by file name): rename it "
                         f"{tpl.name}.py or the template {path.stem!r}")
    try:
        model = tpl.finish(source)
    except ModelError as e:
        raise ModelError(f"{path}: {e}") from None
    model.doc = (module.__doc__ or "").strip()
    model.source_path = path
    model.dependencies = dependencies
    _LOADED[key] = model
    return model


def load_model(name_or_path: str, extra_dirs: Sequence[str | Path] = ()) -> Model:
    """Load a template by name (searching user dirs, then the shipped ones) or by file path."""
    from .modelinfo import model_path

    return load_model_file(model_path(name_or_path, extra_dirs))
