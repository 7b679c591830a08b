"""CasADi SX -> C -> shared library loaded with casadi.external, cached by content hash (the
model's compiled declarations, the versions, the code generator's own source and the build
options), and the warm path: a model's description (modelinfo.py) stored per model file, so a
command on a cached model imports no sympy and does not execute the model file.

The description is valid while the model file's text, the texts of the local modules it
imported, slipgen's version and the describing code are unchanged; the library is valid while
its key (which leaves out gaits, seeds, texts and parameter values) is. Editing a seed thus
re-executes the model file once and compiles nothing."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import time
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from .. import __version__
from ..calls import NumericFunction
from ..errors import CodegenError
from ..modelinfo import ModelInfo, NumericModel, info, model_path, template
from .names import function_names, has_jacobian, mode_bits, unoptimised

# cflags: the phase flows (and the -O level replaced by options_at_level); library_cflags: the
# model library's functions, called from Python a few times per continuation point and once per
# event in the shooting graph (its RK steps, the run time, live in their own libraries at
# steps.OPTIMISATION): at -O0 quad_bound's library compiles in 1.9 s of compiler time against
# 5.4 at -O1, continuation per point on four models the same within noise; event_cflags: the
# impact maps (names.UNOPTIMISED), the largest code
DEFAULT_OPTIONS = {"cflags": ["-O1", "-fPIC", "-shared"], "compiler": "gcc",
                   "library_cflags": ["-O0"], "event_cflags": ["-O0"]}


def cache_dir() -> Path:
    """generated/ in a checkout; else $SLIPGEN_CACHE_DIR or the per-user cache directory."""
    env = os.environ.get("SLIPGEN_CACHE_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2]
    if (repo / "pyproject.toml").is_file() and (repo / "models").is_dir() \
            and os.access(repo, os.W_OK):
        return repo / "generated"          # a checkout (or editable install)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "slipgen"


def _codegen_fingerprint() -> str:
    """Hash of the code generator's source: every module of this package (sorted by name),
    then mechanics.py and model.py, each prefixed by its name."""
    here = Path(__file__).resolve().parent
    files = sorted(here.glob("*.py")) + [here.parent / n for n in ("mechanics.py", "model.py",
                                                                  "modelinfo.py")]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()


@lru_cache(maxsize=None)
def codegen_fingerprint() -> str:
    return _codegen_fingerprint()


def build_key(model: NumericModel, options: dict) -> str:
    """The library's key: the model's compiled content (modelinfo.content_hash), versions, the
    code generator's source and the options."""
    h = hashlib.sha256()
    for part in (info(model).content, __version__, ca.__version__, codegen_fingerprint(),
                 json.dumps(options, sort_keys=True)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:20]


def _sha_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class CompiledModel:
    """A model's compiled functions (casadi.external) plus the symbolic ones for checking."""

    def __init__(self, model: NumericModel, options: dict | None = None,
                 directory: Path | None = None, verbose: bool = False):
        self.model = info(model)                       # the numeric side's view (no sympy)
        self._source = None if isinstance(model, ModelInfo) else model
        if self._source is not None:
            store_description(model)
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
    def source_model(self):
        """The template (model.Model, sympy): executed from its file when first needed."""
        if self._source is None:
            self._source = template(self.model)
        return self._source

    @property
    def symbolic(self):
        if self._symbolic is None:
            from .dynamics import SymbolicFunctions

            self._symbolic = SymbolicFunctions(self.source_model)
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
                    if has_jacobian(name):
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

        base = [f for f in self.options["cflags"] if f != "-shared" and not f.startswith("-O")]
        level = [f for f in self.options["cflags"] if f.startswith("-O")]
        flags = base + list(self.options.get("library_cflags", level))
        once = base + list(self.options.get("event_cflags", []))

        def cost(i):            # compiler time grows with the code and its optimisation
            return sources[i].stat().st_size * (0.2 if unoptimised(sources[i].stem) else 1.0)

        objs = [src.with_suffix(".o") for src in sources]
        # the longest first, so they do not start last
        order = sorted(range(len(sources)), key=lambda i: -cost(i))
        with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
            list(pool.map(lambda i: self._run(
                [self.options["compiler"], *(once if unoptimised(sources[i].stem) else flags),
                 "-c", str(sources[i]), "-o", str(objs[i])]), order))
        return objs

    # -- numeric conveniences -------------------------------------------------------------------
    def params(self, overrides: dict | None = None) -> np.ndarray:
        return np.array(self.model.param_vector(overrides), dtype=float)

    def numeric(self, name: str) -> NumericFunction:
        """functions[name] behind a buffered call (calls.py), made once."""
        if name not in self._numeric:
            self._numeric[name] = NumericFunction(self.functions[name])
        return self._numeric[name]

    def call(self, name: str, *args) -> np.ndarray:
        """functions[name](*args) as a flat array, through a buffered call (calls.py)."""
        return np.ravel(self.numeric(name)(*args))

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


def _digest_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


_VERIFIED: dict[Path, tuple] = {}


def library_ok(path: Path) -> bool:
    """The library at path is whole: its sha256 equals the one recorded beside it when it was
    built (a truncated or overwritten library would crash the process when called, with a
    bus error or a segfault, not an exception). Checked once per file version and process."""
    try:
        st = path.stat()
    except OSError:
        return False
    stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
    if _VERIFIED.get(path) == stamp:
        return True
    try:
        ok = _digest_path(path).read_text().strip() == _sha_file(path)
    except OSError:
        ok = False
    if ok:
        _VERIFIED[path] = stamp
    return ok


def build_libraries(cm: CompiledModel, jobs: dict, what: str, level: str | None = None) -> None:
    """Build the missing or damaged small libraries among jobs {path: () -> [ca.Function]} (the
    phase flows and RK steps beside a model's library): C emitted here, one file per library
    (CasADi's symbolic core is not shared between threads), compiled in parallel and published
    by atomic rename, each followed by its sha256 (library_ok); `level` (e.g. "-O2") replaces
    the model's optimisation flag."""
    missing = {path: make for path, make in jobs.items() if not library_ok(path)}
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
            so = src.with_suffix(".so")
            run_compiler([cm.options["compiler"], *flags, "-shared", str(src), "-o", str(so),
                          "-lm"], what)
            digest = src.with_suffix(".sha256")
            digest.write_text(_sha_file(so) + "\n")
            os.replace(so, target)
            os.replace(digest, _digest_path(target))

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


def options_at_level(level: str) -> dict:
    """Build options with the optimisation flag `level` (e.g. -O2) in place of the default's,
    the other flags in their order: at the default level, the key `solve` builds under."""
    return {"cflags": [level if f.startswith("-O") else f for f in DEFAULT_OPTIONS["cflags"]]}


def compile_model(model: NumericModel, options: dict | None = None) -> CompiledModel:
    """Load (or build) a model's library once per process (a template or its description)."""
    opts = {**DEFAULT_OPTIONS, **(options or {})}
    key = (model.name, build_key(model, opts))
    if key not in _COMPILED:
        _COMPILED[key] = CompiledModel(model, opts)
    return _COMPILED[key]


# -- the warm path: descriptions stored per model file ----------------------------------------

def _description_path(path: Path) -> Path:
    where = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
    return cache_dir() / "models" / f"{path.stem}_{where}.json"


def _stamp() -> dict:
    return {"slipgen": __version__, "describer": codegen_fingerprint()}


def store_description(model) -> None:
    """Write a template's description beside the libraries (atomically; best effort: a
    read-only cache only costs the next command the model file's execution)."""
    if model.source_path is None:
        return
    d = info(model).data
    doc = {**_stamp(), "source_sha256": hashlib.sha256(model.source.encode()).hexdigest(),
           "info": d}
    target = _description_path(Path(model.source_path))
    try:
        old = json.loads(target.read_text())
        if old == json.loads(json.dumps(doc)):
            return
    except (OSError, ValueError):
        pass
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".desc.", dir=target.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except (OSError, TypeError, ValueError):
        pass


def _sha_or_none(path: str) -> str | None:
    try:
        return _sha_file(Path(path))
    except OSError:
        return None


def cached_description(path: Path) -> ModelInfo | None:
    """The stored description of the model file at path, if it is still valid."""
    try:
        doc = json.loads(_description_path(path).read_text())
        source = path.read_bytes()
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or any(doc.get(k) != v for k, v in _stamp().items()):
        return None
    if doc.get("source_sha256") != hashlib.sha256(source).hexdigest():
        return None
    try:
        data = doc["info"]
        if any(_sha_or_none(f) != h for f, h in data["dependencies"].items()):
            return None
        mi = ModelInfo(data)
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    if mi.source_path is None or mi.source_path.resolve() != path.resolve():
        return None
    return mi


def open_model(name_or_path: str, extra_dirs=()) -> NumericModel:
    """A model by name or path for the numeric side: its stored description when valid (no
    sympy, no execution of the model file), else the executed template (described and stored
    for the next time)."""
    path = model_path(name_or_path, extra_dirs)
    mi = cached_description(path)
    if mi is not None:
        return mi
    from ..model import load_model_file

    m = load_model_file(path)
    store_description(m)
    return m
