"""What the numeric side knows of a model, without sympy: names, roles, parameters, legs, gaits.

`describe(model)` reduces a template (model.py, sympy) to plain data; `ModelInfo(data)` answers
the numeric questions from it (state names, roles, parameter vectors, scales, leg swap, held
states). The data is stored beside a model's compiled library (codegen/build.py), so a command
on a cached model neither imports sympy nor executes the model file. Expressions the numeric
side evaluates (total mass, gravity, the rest values of non-leg springs) are kept as text in
the parameters and evaluated with `evaluate` (checked against sympy when described).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path
from typing import Sequence

from .errors import ModelError

LENGTH_SCALE = "l_0"   # the parameter that sets a model's length unit (1 when it has none)

# What the generated `legs(x, p)` function returns for each leg, in this order, leg after leg.
LEG_FIELDS = ("foot_x", "foot_y", "foot_dx", "foot_dy", "length", "length_rate", "angle")

ROLES = ("forward", "vertical", "forward_rate", "vertical_rate")
FORMAT = 4          # of the described data; part of the metadata's validity


def leg_index(i: int, field: str) -> int:
    """Row of `field` of leg i in the output of the generated `legs` function."""
    return len(LEG_FIELDS) * i + LEG_FIELDS.index(field)


@dataclasses.dataclass(frozen=True)
class Parameter:
    """A named model constant (kind 'parameter') or a control input (kind 'control')."""

    name: str
    default: float
    unit: str
    doc: str
    kind: str = "parameter"
    lower: float | None = None
    upper: float | None = None

    @property
    def symbol(self):
        import sympy as sp

        return sp.Symbol(self.name, real=True)


@dataclasses.dataclass(frozen=True)
class LegInfo:
    """A leg as the numeric side sees it: its name, the names of its coordinates, the foot
    directions a contact constrains (Model.contact_rows), its flight law ('spring', 'fixed' or
    None: swing_kind) and, for a massless leg, its flight length (text)."""

    name: str
    massless: bool
    length: str
    angle: str
    thrust: str
    rows: tuple = (0, 1)
    swing: str | None = None
    flight_length: str | None = None


@dataclasses.dataclass(frozen=True)
class DamperInfo:
    name: str


@dataclasses.dataclass(frozen=True)
class TorqueInfo:
    name: str


@dataclasses.dataclass(frozen=True)
class Symmetry:
    """A declared symmetry: a signed permutation of the states, (S x)_i = sign_i x_perm_i, that
    exchanges legs as `legs` says (an involution; checked against the model's elements)."""

    name: str
    perm: tuple[int, ...]
    sign: tuple[float, ...]
    legs: dict

    def apply(self, x):
        """S x for a numpy vector or a list of CasADi expressions."""
        if isinstance(x, (list, tuple)):
            return [x[j] if s > 0 else -x[j] for j, s in zip(self.perm, self.sign)]
        import numpy as np

        x = np.asarray(x)
        return np.asarray(self.sign) * x[list(self.perm)]

    def leg(self, name: str) -> str:
        return self.legs.get(name, name)



def swing_kind(leg) -> str | None:
    """'spring' (SwingSpring), 'fixed' (SwingFixed) or None: a leg's flight law."""
    s = leg.swing
    return s if s is None or isinstance(s, str) else s.kind


def evaluate(code: str, names: Sequence[str], values: Sequence[float]) -> float:
    """The value of an expression written by sympy's Python printer (math module) at the
    named values."""
    env = {"math": math, "float": float, "abs": abs}
    env.update(zip(names, (float(v) for v in values)))
    return float(eval(code, {"__builtins__": {}}, env))   # noqa: S307 (our own printer's text)


class NumericModel:
    """The numeric interface shared by a template (model.Model) and its description."""

    name: str
    params: list
    q: list
    qd: list

    @property
    def nq(self) -> int:
        return len(self.q)

    @property
    def nx(self) -> int:
        return 2 * len(self.q)

    @property
    def state_names(self) -> list[str]:
        if getattr(self, "_state_names", None) is None:
            self._state_names = [str(s) for s in self.q + self.qd]
        return list(self._state_names)

    @property
    def param_names(self) -> list[str]:
        return [p.name for p in self.params]

    @property
    def control_names(self) -> list[str]:
        return [p.name for p in self.params if p.kind == "control"]

    @property
    def leg_names(self) -> list[str]:
        return [l.name for l in self.legs]

    def param(self, name: str) -> Parameter:
        for p in self.params:
            if p.name == name:
                return p
        raise ModelError(f"unknown parameter {name!r} for model {self.name}; "
                         f"known: {', '.join(self.param_names)}")

    def default_params(self) -> dict[str, float]:
        return {p.name: p.default for p in self.params}

    def param_vector(self, overrides: dict[str, float] | None = None) -> list[float]:
        """Parameter values in declaration order, with named overrides checked and bounded."""
        values = self.default_params()
        for k, v in (overrides or {}).items():
            p = self.param(k)
            v = float(v)
            if p.lower is not None and v < p.lower:
                raise ModelError(f"parameter {k}={v} is below its lower bound {p.lower}")
            if p.upper is not None and v > p.upper:
                raise ModelError(f"parameter {k}={v} is above its upper bound {p.upper}")
            values[k] = v
        return [values[n] for n in self.param_names]

    def _expressions(self) -> dict:
        return info(self)._expressions()      # a template: from its description

    def scales(self, params: Sequence[float] | None = None,
               length: float | None = None) -> dict[str, float]:
        """Units at parameters p (declaration order; the defaults if None): length L (l_0, or
        `length`), gravity g, total mass M, time sqrt(L/g), velocity sqrt(g L), force M g and
        energy M g L."""
        p = [p.default for p in self.params] if params is None else [float(v) for v in params]
        key = (tuple(p), length)
        cache = self.__dict__.setdefault("_scales_cache", {})
        if key not in cache:
            if len(cache) > 256:
                cache.clear()
            names, ex = self.param_names, self._expressions()
            M = evaluate(ex["mass"], names, p)
            g = evaluate(ex["gravity"], names, p)
            if length is not None:
                L = float(length)
            else:
                L = p[names.index(LENGTH_SCALE)] if LENGTH_SCALE in names else 1.0
            cache[key] = {"length": L, "gravity": g, "mass": M,
                          "time": math.sqrt(L / max(g, 1e-12)), "velocity": math.sqrt(g * L),
                          "force": M * g, "energy": M * g * L}
        return dict(cache[key])

    def rest_values(self, p: Sequence[float]) -> dict[int, float]:
        """{coordinate index: rest value at p} of the springs on single coordinates other than
        the body's (thrust switches off): the default apex values of those coordinates."""
        names = self.param_names
        return {int(i): evaluate(code, names, p)
                for i, code in self._expressions()["rest"].items()}

    def body_values(self, p: Sequence[float]) -> list[tuple[str, str, str, float]]:
        """(body, 'mass' or 'inertia', expression text, value at p) of every point mass and
        rigid body (nan where the expression has no real value)."""
        names, out = self.param_names, []
        for b in self._expressions()["bodies"]:
            try:
                v = evaluate(b["code"], names, p)
            except (ValueError, ZeroDivisionError, OverflowError):
                v = math.nan
            out.append((b["body"], b["what"], b["text"], v))
        return out

    def nonconservative_reasons(self) -> list[str]:
        """Why total energy is not a first integral of a stride (empty when it is): dampers,
        controls, torques, and touchdowns of legs with a foot mass (the impulse map removes
        the foot's kinetic energy)."""
        why = []
        if self.dampers:
            why.append("dampers " + ", ".join(d.name for d in self.dampers))
        if self.control_names:
            why.append("controls " + ", ".join(self.control_names))
        if self.torques:
            why.append("torques " + ", ".join(t.name for t in self.torques))
        massive = [l.name for l in self.legs if not l.massless]
        if massive:
            why.append("touchdown losses of the foot mass of leg(s) " + ", ".join(massive))
        lossy = self.flight_springs
        if lossy:
            why.append("springs on a massless leg's coordinates whose energy the flight does "
                       "not carry (" + ", ".join(lossy) + ")")
        return why

    @property
    def conservative(self) -> bool:
        """Derived: no damper, control or torque and no foot mass touching down, so total
        energy is a first integral of every stride."""
        return not self.nonconservative_reasons()

    def swings_through_ground(self, leg_name: str) -> bool:
        """May this leg's foot pass below the ground in swing (Template.swing_through_ground:
        a massless leg of fixed flight length, when the model allows it; a massive foot of a
        model with more than one leg, when the model declares it)?"""
        leg = self.legs[self.leg_names.index(leg_name)]
        if not self.swing_through:
            return False
        if leg.massless:
            return leg.flight_length is not None
        return bool(self.swing_through_massive and len(self.legs) > 1)

    def held_in_flight(self, legs: Sequence[str] | None = None) -> list[int]:
        """State indices a massless leg holds fixed in flight (length and its rate; the angle
        and its rate too for a fixed angle of attack): not coordinates of the apex section.
        legs: only these legs (those in flight at the section; default all)."""
        held = []
        for leg in self.legs:
            if not leg.massless or (legs is not None and leg.name not in legs):
                continue
            coords = [leg.length] + ([leg.angle] if swing_kind(leg) == "fixed" else [])
            for c in coords:
                i = self.q.index(c)
                held += [i, self.nq + i]
        return sorted(held)

    def leg_swap(self) -> list[int]:
        """The state permutation of the model's symmetry (leg_symmetry; signs in its .sign)."""
        return list(self.leg_symmetry().perm)

    def reset_deficiency(self, contacts, symmetry: str | None = None) -> int:
        """The zero multipliers a stride through stance phases with these contact sets has by
        structure (floquet.trivial_zeros). A pinned foot mass makes its stance states a
        manifold 3 dimensions below the section (+ time): its height and both velocities are
        forgotten (2 for a foot that cannot move sideways, see contact_rows); the largest such
        loss of one phase counts (the feet couple to the body, so the losses of different
        phases are in general position). A massless leg forgets the rate of its swing angle
        (a swing spring; nothing for a fixed angle, which is held); it does not act on the
        body in flight, so these losses add over the distinct legs that touch down (for
        'swap' with their partners, as the half stride's square is the full stride; for
        'tied' a pair exchanged by the symmetry counts once)."""
        sym = self.leg_symmetry() if symmetry else None
        by_name = {l.name: l for l in self.legs}

        def orbit_reps(names):
            if symmetry != "tied":
                return sorted(names)
            seen, kept = set(), []
            for n in sorted(names):
                if n not in seen:
                    seen |= {n, sym.leg(n)}
                    kept.append(n)
            return kept

        massive = max((sum(1 + len(self.contact_rows(by_name[n])) for n in orbit_reps(c)
                            if not by_name[n].massless) for c in contacts), default=0)
        touched = set().union(*[set(c) for c in contacts]) if contacts else set()
        if symmetry == "swap":
            touched |= {sym.leg(n) for n in touched}
        massless = sum(1 for n in orbit_reps(touched) if by_name[n].massless
                       and swing_kind(by_name[n]) == "spring")
        return massive + massless


class ModelInfo(NumericModel):
    """A model described by `describe` (plain data, e.g. read back from the cache)."""

    def __init__(self, data: dict):
        self.data = data
        self.name = data["name"]
        self.summary = data["summary"]
        self.doc = data["doc"]
        self.q = list(data["q"])
        self.qd = list(data["qd"])
        self.forward = data["forward"]
        self.vertical = data["vertical"]
        self.params = [Parameter(**p) for p in data["params"]]
        self.legs = [LegInfo(**{**l, "rows": tuple(l["rows"])}) for l in data["legs"]]
        self.dampers = [DamperInfo(n) for n in data["dampers"]]
        self.torques = [TorqueInfo(n) for n in data["torques"]]
        self.flight_springs = list(data["flight_springs"])
        self.gaits = data["gaits"]
        self.hash = data["hash"]
        self.content = data["content"]
        self.switch_controls = {k: list(v) for k, v in data["switch_controls"].items()}
        self.swing_through = bool(data["swing_through"])
        self.swing_through_massive = bool(data["swing_through_massive"])
        self.source_path = Path(data["source_path"]) if data.get("source_path") else None
        self._roles = data["roles"]
        self._thrust_legs = list(data["thrust_legs"])
        sym = data["symmetry"]
        self._symmetry = sym if isinstance(sym, str) else Symmetry(
            sym["name"], tuple(int(i) for i in sym["perm"]),
            tuple(float(v) for v in sym["sign"]), dict(sym["legs"]))

    def __repr__(self) -> str:
        return f"ModelInfo({self.name!r})"

    def nonconservative_reasons(self) -> list[str]:
        if getattr(self, "_why", None) is None:        # immutable: computed once
            self._why = NumericModel.nonconservative_reasons(self)
        return list(self._why)

    def __eq__(self, other) -> bool:
        return isinstance(other, ModelInfo) and other.data == self.data

    def __hash__(self) -> int:
        return hash((self.name, self.hash, self.content))

    def _expressions(self) -> dict:
        return self.data["expressions"]

    def role(self, role: str) -> str | None:
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}")
        return self._roles[role]

    def contact_rows(self, leg: LegInfo) -> list[int]:
        return list(leg.rows)

    @property
    def thrust_legs(self) -> list[str]:
        return list(self._thrust_legs)

    def leg_symmetry(self) -> Symmetry:
        if isinstance(self._symmetry, str):
            raise ModelError(self._symmetry)
        return self._symmetry


def info(model) -> ModelInfo:
    """The description of a template (computed once per Model) or the ModelInfo itself."""
    if isinstance(model, ModelInfo):
        return model
    cached = model.__dict__.get("_info")
    if cached is None:
        cached = model.__dict__["_info"] = ModelInfo(describe(model))
    return cached


# -- describing a template (sympy) ------------------------------------------------------------

def _canonical(value) -> str:
    """A deterministic text of a declaration (sympy objects by srepr, dataclasses by field)."""
    import sympy as sp

    if isinstance(value, sp.Basic):
        return sp.srepr(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = [f.name for f in dataclasses.fields(value)]
        if isinstance(value, Parameter):      # values and texts are not compiled
            fields = ["name", "kind"]
        return type(value).__name__ + "(" + ",".join(
            f"{f}={_canonical(getattr(value, f))}" for f in fields) + ")"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_canonical(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{_canonical(k)}:{_canonical(v)}"
                              for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))) + "}"
    if isinstance(value, (str, int, float, bool, type(None))):
        return repr(value)
    if callable(value) and hasattr(value, "__qualname__"):
        return f"{getattr(value, '__module__', '')}.{value.__qualname__}"
    if hasattr(value, "__dict__"):        # another declaration object: its fields, not its id
        return type(value).__name__ + _canonical(dict(vars(value)))
    return repr(value)


# Model attributes that do not enter the compiled code (everything else does, so a declaration
# added to the API is part of the key unless it is named here).
NOT_COMPILED = frozenset({"name", "summary", "doc", "gaits", "source", "source_path",
                          "dependencies", "_info", "_state_names", "_scales_cache",
                          "_symmetry"})


def content_hash(model) -> str:
    """Hash of everything of a template that its compiled code depends on: all declarations
    but the gaits (patterns, seeds), texts, parameter values and bounds."""
    h = hashlib.sha256()
    for k in sorted(model.__dict__):
        if k in NOT_COMPILED:
            continue
        h.update(k.encode() + b"=" + _canonical(model.__dict__[k]).encode() + b"\0")
    return h.hexdigest()[:20]


def _code(expr, model, check: str) -> str:
    """sympy's str of expr, verified to evaluate (here, at the defaults) to what sympy gives."""
    import sympy as sp

    expr = sp.sympify(expr)
    code = sp.pycode(expr, fully_qualified_modules=True, full_prec=True)
    names = model.param_names
    p = [q.default for q in model.params]
    want = float(expr.subs({sp.Symbol(n, real=True): v for n, v in zip(names, p)}))
    try:
        got = evaluate(code, names, p)
    except Exception as e:
        raise ModelError(f"model {model.name}: {check} {code!r} cannot be evaluated "
                         f"numerically ({e})") from None
    if not math.isclose(got, want, rel_tol=1e-12, abs_tol=1e-12):
        raise ModelError(f"model {model.name}: {check} {code!r} evaluates to {got}, not {want}")
    return code


def describe(model) -> dict:
    """The plain-data description of a template (JSON-serialisable)."""
    import sympy as sp

    mass = sum((pm.mass for pm in model.point_masses), sp.Integer(0)) + \
        sum((b.mass for b in model.rigid_bodies), sp.Integer(0))
    thrust_off = {leg.thrust: 0 for leg in model.legs}
    rest = {}
    for s in model.springs:
        if s.coordinate in model.q and s.coordinate not in (model.forward, model.vertical):
            rest[str(model.q.index(s.coordinate))] = _code(sp.sympify(s.rest).subs(thrust_off),
                                                           model, f"rest of spring {s.name}")
    controls = set(model.control_names)
    switch = {}
    for leg in model.legs:
        names = set()
        for s in model.springs:
            syms = {str(v) for v in s.rest.free_symbols}
            if str(leg.thrust) in syms:
                names |= syms & controls
        switch[leg.name] = sorted(names)
    try:
        s = model.leg_symmetry()
        symmetry: dict | str = {"name": s.name, "perm": list(s.perm), "sign": list(s.sign),
                                "legs": dict(s.legs)}
    except ModelError as e:
        symmetry = str(e)
    bodies = []
    for b in [*model.point_masses, *model.rigid_bodies]:
        for what in ("mass", "inertia"):
            expr = getattr(b, what, None)
            if expr is not None:
                bodies.append({"body": b.name, "what": what, "text": str(expr),
                               "code": _code(expr, model, f"{what} of {b.name}")})
    return {
        "format": FORMAT, "name": model.name, "summary": model.summary, "doc": model.doc,
        "q": [str(s) for s in model.q], "qd": [str(s) for s in model.qd],
        "forward": None if model.forward is None else str(model.forward),
        "vertical": None if model.vertical is None else str(model.vertical),
        "params": [dataclasses.asdict(p) for p in model.params],
        "legs": [{"name": l.name, "massless": bool(l.massless), "length": str(l.length),
                  "angle": str(l.angle), "thrust": str(l.thrust),
                  "rows": list(model.contact_rows(l)), "swing": swing_kind(l),
                  "flight_length": None if l.flight_length is None else str(l.flight_length)}
                 for l in model.legs],
        "dampers": [d.name for d in model.dampers], "torques": [t.name for t in model.torques],
        "flight_springs": list(model.flight_springs),
        "gaits": model.gaits, "hash": model.hash, "content": content_hash(model),
        "switch_controls": switch, "swing_through": bool(model.swing_through),
        "swing_through_massive": bool(model.swing_through_massive),
        "roles": {r: model.role(r) for r in ROLES}, "thrust_legs": list(model.thrust_legs),
        "symmetry": symmetry,
        "expressions": {"mass": _code(mass, model, "total mass"),
                        "gravity": _code(model.gravity, model, "gravity"), "rest": rest,
                        "bodies": bodies},
        "source_path": str(model.source_path) if model.source_path else None,
        "dependencies": dict(getattr(model, "dependencies", {}) or {}),
    }


# -- finding model files (no execution) -------------------------------------------------------

_BUILTIN_DIR = Path(__file__).resolve().parent / "models"


def builtin_models_dir() -> Path:
    """The shipped templates: slipgen/models is the installed location of the repo's models/."""
    if _BUILTIN_DIR.is_dir():
        return _BUILTIN_DIR
    return Path(__file__).resolve().parent.parent / "models"


def model_dirs(extra: Sequence[str | Path] = ()) -> list[Path]:
    import os

    dirs = [Path(p) for p in extra]
    env = os.environ.get("SLIPGEN_MODELS_PATH", "")
    dirs += [Path(p) for p in env.split(os.pathsep) if p]
    dirs.append(builtin_models_dir())
    return dirs


def available_models(extra: Sequence[str | Path] = ()) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for d in model_dirs(extra):
        if not d.is_dir():
            continue
        for f in sorted(d.glob("*.py")):
            if f.name.startswith("_"):
                continue
            found.setdefault(f.stem, f)
    return found


def model_path(name_or_path: str, extra_dirs: Sequence[str | Path] = ()) -> Path:
    """The file of a template given by name (user dirs first) or by path."""
    if name_or_path.endswith(".py") or "/" in name_or_path:
        return Path(name_or_path)
    models = available_models(extra_dirs)
    if name_or_path not in models:
        raise ModelError(f"unknown model {name_or_path!r}; known models: "
                         f"{', '.join(sorted(models))}")
    return models[name_or_path]


def template(model):
    """The template (model.Model, sympy) of a model or of its description (executing its file,
    which must still describe the same compiled content)."""
    if not isinstance(model, ModelInfo):
        return model
    from .model import load_model_file

    if model.source_path is None:
        raise ModelError(f"model {model.name}: no model file")
    m = load_model_file(model.source_path)
    if info(m).content != model.content:
        raise ModelError(f"model file {model.source_path} changed while in use")
    return m
