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
from pathlib import Path
from typing import Sequence

import sympy as sp

from .errors import ModelError
from .modelinfo import LEG_FIELDS, LENGTH_SCALE, NumericModel, Parameter, leg_index  # noqa: F401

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
class SwingSpring:
    """Flight law of a massless leg: a virtual foot of vanishing mass, polar frequency w."""

    omega_sq: sp.Expr
    rest_angle: sp.Expr


@dataclasses.dataclass(frozen=True)
class SwingFixed:
    """Flight law of Blickhan's SLIP: the leg is put at a fixed angle at liftoff and held."""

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
        self.gravity: sp.Expr | None = None
        self.vertical: sp.Symbol | None = None
        self.forward: sp.Symbol | None = None
        self.gaits: dict[str, dict] = {}

    # -- declarations -------------------------------------------------------------------------
    def coordinates(self, names: str) -> tuple[sp.Symbol, ...]:
        """Declare generalized coordinates; velocities are named d<name> (x -> dx)."""
        out = []
        for n in names.split():
            self._check_new(n)
            s = sp.Symbol(n, real=True)
            self._q.append(s)
            self._qd.append(sp.Symbol("d" + n, real=True))
            out.append(s)
        if self.forward is None and out:
            self.forward = out[0]
        if self.vertical is None and len(out) > 1:
            self.vertical = out[1]
        return tuple(out)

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
        pos = (sp.sympify(position[0]), sp.sympify(position[1]))
        self.point_masses.append(PointMass(name, sp.sympify(mass), pos))
        return pos

    def rigid_body(self, name: str, mass, inertia, position: Sequence, angle) -> None:
        pos = (sp.sympify(position[0]), sp.sympify(position[1]))
        self.rigid_bodies.append(RigidBody(name, sp.sympify(mass), sp.sympify(inertia), pos,
                                           sp.sympify(angle)))

    def spring(self, name: str, stiffness, coordinate, rest) -> None:
        self.springs.append(Spring(name, sp.sympify(stiffness), sp.sympify(coordinate),
                                   sp.sympify(rest)))

    def damper(self, name: str, coefficient, coordinate) -> None:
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

    def gait(self, name: str, pattern: str, seed: dict, summary: str = "", **options) -> None:
        """Register a shipped gait: a pattern name (see hybrid.py) and a seed orbit.

        seed: {"apex": {state: value}, "controls": {...}, "durations": [...], "fix": {...}}
        """
        self.gaits[name] = dict(pattern=pattern, seed=seed, summary=summary, options=options)

    # -- helpers --------------------------------------------------------------------------------
    def _check_new(self, name: str) -> None:
        if not NAME_RE.match(name):
            raise ModelError(f"{name!r} is not a valid name")
        taken = {str(s) for s in self._q + self._qd} | {p.name for p in self.params}
        if name in taken or ("d" + name) in taken:
            raise ModelError(f"name {name!r} is declared twice")

    def _add_leg(self, leg: Leg) -> None:
        if any(l.name == leg.name for l in self.legs):
            raise ModelError(f"leg {leg.name!r} declared twice")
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
        self.gaits = dict(tpl.gaits)
        self.source = source
        self.source_path: Path | None = None
        if tpl.gravity is None:
            raise ModelError(f"model {self.name}: no gravity declared (set_gravity)")
        self.gravity = tpl.gravity
        self.vertical = tpl.vertical
        self.forward = tpl.forward
        self._validate()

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

    @property
    def conservative(self) -> bool:
        """No damper and no control: total energy is a first integral of every stride."""
        return not self.dampers and not self.control_names

    @property
    def hash(self) -> str:
        return hashlib.sha256(self.source.encode()).hexdigest()[:16]

    def held_in_flight(self) -> list[int]:
        """State indices a massless leg holds fixed in flight (length and its rate; the angle
        and its rate too for a fixed angle of attack): not coordinates of the apex section."""
        held = []
        for leg in self.legs:
            if not leg.massless:
                continue
            coords = [leg.length] + ([leg.angle] if isinstance(leg.swing, SwingFixed) else [])
            for c in coords:
                i = self.q.index(c)
                held += [i, self.nq + i]
        return sorted(held)

    def leg_swap(self) -> list[int]:
        """State permutation exchanging legs R and L (coordinates named *_R <-> *_L)."""
        names = self.state_names
        perm = []
        for n in names:
            if n.endswith("_R"):
                n2 = n[:-2] + "_L"
            elif n.endswith("_L"):
                n2 = n[:-2] + "_R"
            else:
                n2 = n
            if n2 not in names:
                raise ModelError(f"model {self.name}: no partner state {n2} for leg swap")
            perm.append(names.index(n2))
        return perm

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
