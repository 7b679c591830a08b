"""sympy -> CasADi SX -> C -> shared library loaded with casadi.external, cached by content hash.

Every function takes the state x = (q, qd), the parameter vector p (parameters then controls, in
declaration order) and, where it matters, 0/1 thrust flags per leg s. The contact set is part of
the function: one function per set of pinned feet ("mode" bits, one per leg: dynamics_10 has
leg 1 pinned and leg 2 free), so that CasADi sees the KKT system's structure (a flight mode
needs only M's solve).

    dynamics_<mode>(x, p, s)      -> xdot = (qd, qdd)
    contact_force_<mode>(x, p, s) -> lambda (2 per leg, zero for legs not in contact)
    impact_<mode>(x, p)           -> x+ after touchdown into that contact set (impulse map 3.11)
    liftoff(x, p, m)          -> x+ after legs in mask m lift off (massless legs: held length)
    legs(x, p)                -> per leg: foot x, foot y, foot dx, foot dy, length, rate, angle
    energy(x, p, s)           -> (kinetic, gravitational, elastic)
    damping_power(x, p)       -> d(qd) . qd  (dissipated power, >= 0)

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

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from functools import cached_property, lru_cache
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from . import __version__
from .calls import NumericFunction
from .errors import CodegenError
from .mechanics import Mechanics
from .model import LEG_FIELDS, Model

MODE_FUNCTIONS = ("dynamics", "contact_force", "impact")
COMMON_FUNCTIONS = ("liftoff", "legs", "energy", "damping_power")


def mode_bits(c) -> str:
    """'10' for contact flags (1, 0): the suffix of a mode function's name."""
    return "".join("1" if float(v) > 0.5 else "0" for v in c)


def function_names(n_legs: int) -> list[str]:
    import itertools

    modes = ["".join(b) for b in itertools.product("01", repeat=n_legs)]
    return [f"{f}_{m}" for f in MODE_FUNCTIONS for m in modes] + list(COMMON_FUNCTIONS)

DEFAULT_OPTIONS = {"cflags": ["-O1", "-fPIC", "-shared"], "compiler": "gcc"}


# -- sympy -> CasADi --------------------------------------------------------------------------

_UNARY = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan, sp.sinh: ca.sinh, sp.cosh: ca.cosh,
    sp.tanh: ca.tanh, sp.Abs: ca.fabs, sp.sign: ca.sign,
}


def to_casadi(expr: sp.Expr, table: dict, cache: dict | None = None):
    """Translate a sympy expression tree into CasADi, sharing common subtrees."""
    cache = {} if cache is None else cache

    def tr(e):
        if e in cache:
            return cache[e]
        if e in table:
            r = table[e]
        elif e.is_Number:
            r = float(e)
        elif e is sp.pi:
            r = float(np.pi)
        elif e.is_Add:
            args = [tr(a) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = r + a
        elif e.is_Mul:
            args = [tr(a) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = r * a
        elif e.is_Pow:
            base, ex = e.args
            b = tr(base)
            if ex == sp.Rational(1, 2):
                r = ca.sqrt(b)
            elif ex == -1:
                r = 1 / b
            elif ex.is_Integer and abs(int(ex)) <= 4:
                n = int(ex)
                r = b
                for _ in range(abs(n) - 1):
                    r = r * b
                if n < 0:
                    r = 1 / r
            else:
                r = b ** tr(ex)
        elif e.func in _UNARY:
            r = _UNARY[e.func](tr(e.args[0]))
        elif e.func == sp.atan2:
            r = ca.atan2(tr(e.args[0]), tr(e.args[1]))
        elif isinstance(e, sp.Piecewise):
            r = None
            for val, cond in reversed(e.args):
                v = tr(val)
                r = v if (cond is sp.true or r is None) else ca.if_else(tr_cond(cond), v, r)
        elif e.func in (sp.Max, sp.Min):
            f = ca.fmax if e.func == sp.Max else ca.fmin
            args = [tr(a) for a in e.args]
            r = args[0]
            for a in args[1:]:
                r = f(r, a)
        else:
            raise CodegenError(f"cannot translate sympy {e.func.__name__} to CasADi")
        cache[e] = r
        return r

    def tr_cond(c):
        if isinstance(c, sp.core.relational.Relational):
            a, b = tr(c.lhs), tr(c.rhs)
            return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b,
                    "==": a == b, "!=": a != b}[c.rel_op]
        if isinstance(c, sp.And):
            r = tr_cond(c.args[0])
            for a in c.args[1:]:
                r = ca.logic_and(r, tr_cond(a))
            return r
        if isinstance(c, sp.Or):
            r = tr_cond(c.args[0])
            for a in c.args[1:]:
                r = ca.logic_or(r, tr_cond(a))
            return r
        raise CodegenError(f"cannot translate condition {c}")

    return tr(sp.sympify(expr))


def matrix_to_casadi(m: sp.Matrix, table: dict, cache: dict) -> ca.SX:
    out = ca.SX(m.shape[0], m.shape[1])
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if m[i, j] != 0:
                out[i, j] = to_casadi(m[i, j], table, cache)
    return out


# -- symbolic CasADi functions ----------------------------------------------------------------

class SymbolicFunctions:
    """The model's CasADi SX functions (evaluated in CasADi's virtual machine)."""

    def __init__(self, model: Model, mech: Mechanics | None = None):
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
        JT = ca.horzcat(*[P["J"][i].T * c[i] for i in range(L)])
        top = ca.horzcat(M, -JT)
        bot = ca.horzcat(ca.vertcat(*[P["J"][i] * c[i] for i in range(L)]),
                         ca.diag(ca.vertcat(*[ca.vertcat(1 - c[i], 1 - c[i]) for i in range(L)])))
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
        D, LT, perm = ca.ldl(P["M"], True)
        Lu = ca.SX.eye(n) + LT.T                       # M[perm, perm] = Lu diag(D) Lu^T

        def m_solve(B):
            Y = ca.solve(Lu, B[perm, :])               # triangular solves
            Y = ca.solve(Lu.T, Y / ca.repmat(D, 1, B.shape[1]))
            X = ca.SX(B.shape[0], B.shape[1])
            X[perm, :] = Y
            return X

        a0 = m_solve(f)
        lam = ca.SX(2 * L, 1)
        on = [i for i in range(L) if c[i]]
        if not on:
            return a0, lam
        Jc = ca.vertcat(*[P["J"][i] for i in on])
        MiJT = m_solve(Jc.T)
        lam_c = ca.solve(ca.mtimes(Jc, MiJT),
                         -ca.vertcat(*[P["Jdqd"][i] for i in on]) - ca.mtimes(Jc, a0))
        for k, i in enumerate(on):
            lam[2 * i:2 * i + 2] = lam_c[2 * k:2 * k + 2]
        return a0 + ca.mtimes(MiJT, lam_c), lam

    def _mode_functions(self, c: list[float]) -> dict[str, ca.Function]:
        mdl = self.model
        n, L = mdl.nq, len(mdl.legs)
        x, p, s = self.x, self.p, self.s
        qd = x[n:]
        bits = mode_bits(c)
        qdd, lam = self._accelerations(c)
        F = {f"dynamics_{bits}": ca.Function(f"dynamics_{bits}", [x, p, s],
                                             [ca.vertcat(qd, qdd)], ["x", "p", "s"], ["xdot"]),
             f"contact_force_{bits}": ca.Function(f"contact_force_{bits}", [x, p, s], [lam],
                                                  ["x", "p", "s"], ["lam"])}
        Av, _ = self._kkt(c, velocity_rows=True)
        Mv = Av[:n, :n]
        rhs_v = ca.vertcat(ca.mtimes(Mv, qd), ca.SX(2 * L, 1))
        qd_plus = ca.solve(Av, rhs_v)[:n]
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
        return F

    def mode(self, name: str, c) -> ca.Function:
        return self.functions[f"{name}_{mode_bits(c)}"]


# -- cache and compilation --------------------------------------------------------------------

def cache_dir() -> Path:
    """generated/ in a checkout; else $SLIPGEN_CACHE_DIR or the per-user cache directory."""
    env = os.environ.get("SLIPGEN_CACHE_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parent.parent
    if (repo / "pyproject.toml").is_file() and (repo / "models").is_dir() \
            and os.access(repo, os.W_OK):
        return repo / "generated"          # a checkout (or editable install)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "slipgen"


def _codegen_fingerprint() -> str:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in ("codegen.py", "mechanics.py", "model.py"):
        h.update((here / f).read_bytes())
    return h.hexdigest()


def build_key(model: Model, options: dict) -> str:
    h = hashlib.sha256()
    for part in (model.source, __version__, ca.__version__, _codegen_fingerprint(),
                 json.dumps(options, sort_keys=True)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:20]


def _sha_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class CompiledModel:
    """A model's compiled functions (casadi.external) plus the symbolic ones for checking."""

    def __init__(self, model: Model, options: dict | None = None, directory: Path | None = None,
                 verbose: bool = False):
        self.model = model
        self.options = {**DEFAULT_OPTIONS, **(options or {})}
        self.key = build_key(model, self.options)
        self.directory = Path(directory) if directory else cache_dir()
        self.stem = f"{model.name}_{self.key}"
        self.library = self.directory / f"{self.stem}.so"
        self.manifest = self.directory / f"{self.stem}.json"
        self.timings: dict[str, float] = {}
        self.built = False
        self.verbose = verbose
        self._symbolic: SymbolicFunctions | None = None
        self._numeric: dict[str, NumericFunction] = {}
        self.functions = self._load_or_build()

    @property
    def symbolic(self) -> SymbolicFunctions:
        if self._symbolic is None:
            self._symbolic = SymbolicFunctions(self.model)
        return self._symbolic

    def _valid_cache(self) -> bool:
        if not (self.library.is_file() and self.manifest.is_file()):
            return False
        try:
            info = json.loads(self.manifest.read_text())
            return info.get("sha256") == _sha_file(self.library) and info.get("key") == self.key
        except (OSError, ValueError):
            return False

    def _load(self) -> dict[str, ca.Function]:
        return {name: ca.external(name, str(self.library))
                for name in function_names(len(self.model.legs))}

    def _load_or_build(self) -> dict[str, ca.Function]:
        t0 = time.perf_counter()
        if self._valid_cache():
            try:
                funcs = self._load()
                self.timings["load"] = time.perf_counter() - t0
                return funcs
            except RuntimeError:
                pass  # unloadable library: rebuild below
        self._build()
        t1 = time.perf_counter()
        funcs = self._load()
        self.timings["load"] = time.perf_counter() - t1
        return funcs

    def _build(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        sym = self.symbolic
        funcs = sym.functions
        self.timings["derive"] = time.perf_counter() - t0
        tmp = Path(tempfile.mkdtemp(prefix=f".{self.stem}.", dir=self.directory))
        try:
            t1 = time.perf_counter()
            sources = []
            old = os.getcwd()
            os.chdir(tmp)
            try:
                # one translation unit per function (+ its Jacobian), compiled in parallel
                for name in function_names(len(self.model.legs)):
                    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
                    cg.add(funcs[name])
                    cg.add(funcs[name].jacobian())
                    cg.generate()
                    sources.append(tmp / f"{name}.c")
            finally:
                os.chdir(old)
            self.timings["emit"] = time.perf_counter() - t1
            t2 = time.perf_counter()
            objects = self._compile_parallel(sources)
            so_tmp = tmp / f"{self.stem}.so"
            self._run([self.options["compiler"], "-shared", *map(str, objects), "-o",
                       str(so_tmp), "-lm"])
            self.timings["compile"] = time.perf_counter() - t2
            # publish atomically: the library, then the manifest naming its hash
            with open(tmp / f"{self.stem}.c", "w") as out:
                for src in sources:
                    out.write(src.read_text())
            os.replace(tmp / f"{self.stem}.c", self.directory / f"{self.stem}.c")
            os.replace(so_tmp, self.library)
            man_tmp = tmp / "manifest.json"
            man_tmp.write_text(json.dumps({
                "model": self.model.name, "key": self.key, "sha256": _sha_file(self.library),
                "slipgen": __version__, "casadi": ca.__version__, "options": self.options,
                "model_hash": self.model.hash, "timings": self.timings}, indent=1))
            os.replace(man_tmp, self.manifest)
            self.built = True
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def _run(self, cmd: list[str]) -> None:
        run_compiler(cmd, self.model.name)

    def _compile_parallel(self, sources: list[Path]) -> list[Path]:
        from concurrent.futures import ThreadPoolExecutor

        flags = [f for f in self.options["cflags"] if f != "-shared"]
        objs = [src.with_suffix(".o") for src in sources]
        # largest first, so the long ones do not start last
        order = sorted(range(len(sources)), key=lambda i: -sources[i].stat().st_size)
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            list(pool.map(lambda i: self._run([self.options["compiler"], *flags, "-c",
                                               str(sources[i]), "-o", str(objs[i])]), order))
        return objs

    # -- numeric conveniences -------------------------------------------------------------------
    def params(self, overrides: dict | None = None) -> np.ndarray:
        return np.array(self.model.param_vector(overrides), dtype=float)

    def call(self, name: str, *args) -> np.ndarray:
        """functions[name](*args) as a flat array, through a buffered call (calls.py)."""
        if name not in self._numeric:
            self._numeric[name] = NumericFunction(self.functions[name])
        return np.ravel(self._numeric[name](*args))

    def mode(self, name: str, c) -> ca.Function:
        """The compiled `name` function of the contact set c (flags per leg)."""
        return self.functions[f"{name}_{mode_bits(c)}"]


def run_compiler(cmd: list[str], what: str) -> None:
    """Run a compiler command; a failure is a CodegenError with its first line."""
    try:
        r = subprocess.run(cmd, capture_output=True, text=True)
    except FileNotFoundError:
        raise CodegenError(f"C compiler {cmd[0]!r} not found") from None
    if r.returncode != 0:
        first = (r.stderr.strip().splitlines() or ["unknown error"])[0]
        raise CodegenError(f"compiling {what} failed: {first}")


@lru_cache(maxsize=None)
def source_hash(path: str) -> str:
    """sha256 of a builder's source file (part of its libraries' cache keys), read once."""
    return _sha_file(Path(path))


def build_libraries(cm: CompiledModel, jobs: dict, what: str, level: str | None = None) -> None:
    """Build the missing small libraries among jobs {path: () -> [ca.Function]} (the phase
    flows and RK steps beside a model's library): C emitted here, one file per library
    (CasADi's symbolic core is not shared between threads), compiled in parallel and published
    by atomic rename; `level` (e.g. "-O2") replaces the model's optimisation flag."""
    missing = {path: make for path, make in jobs.items() if not path.is_file()}
    if not missing:
        return
    flags = [f for f in cm.options["cflags"] if f != "-shared"]
    if level:
        flags = [level] + [f for f in flags if not f.startswith("-O")]
    tmps, sources = [], []
    try:
        for path, make in missing.items():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(tempfile.mkdtemp(prefix=".build.", dir=path.parent))
            tmps.append(tmp)
            cg = ca.CodeGenerator("lib.c", {"with_header": False})
            for f in make():
                cg.add(f)
            cg.generate(str(tmp) + os.sep)
            sources.append((tmp / "lib.c", path))

        def compile_one(job):
            src, target = job
            run_compiler([cm.options["compiler"], *flags, "-shared", str(src), "-o",
                          str(src.with_suffix(".so")), "-lm"], what)
            os.replace(src.with_suffix(".so"), target)

        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            list(pool.map(compile_one, sources))
    finally:
        for tmp in tmps:
            shutil.rmtree(tmp, ignore_errors=True)


@lru_cache(maxsize=None)
def load_library(path: Path):
    """The shared library at path, loaded once per process with ctypes."""
    import ctypes

    try:
        return ctypes.CDLL(str(path))
    except OSError as e:
        raise CodegenError(f"cannot load {path}: {e}") from None


_COMPILED: dict[tuple[str, str], CompiledModel] = {}


def compile_model(model: Model, options: dict | None = None) -> CompiledModel:
    """Load (or build) a model's library once per process."""
    opts = {**DEFAULT_OPTIONS, **(options or {})}
    key = (model.name, build_key(model, opts))
    if key not in _COMPILED:
        _COMPILED[key] = CompiledModel(model, opts)
    return _COMPILED[key]
