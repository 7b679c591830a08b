"""Batches of jobs from a TOML file, on local worker processes or a dask.distributed cluster.

Job file:

    [defaults]                 # optional: merged into every job
    timeout = 600              # seconds per job

    [[jobs]]
    command = "solve"          # solve | continue | atlas | design | optimize
    model = "nc_hopper"
    gait = "HP"
    fix = { y = 2.0 }          # as --fix;  set = {...} as --set;  control = {...} as --control
    [jobs.sweep]               # optional: the cartesian product of these lists
    "fix.y" = [1.2, 1.5, 2.0]

    solve:    floquet, check, energetics
    continue: from = { y = 1.1 }, to = { y = 3.0 }, max_points, ds, ds_max, ds_near, switch, limits
    atlas:    depth, y_min, y_max, max_points, branch_points, ds_max, limits,
              start = ["walk.json"] (orbit files whose families start the atlas too, as
              `atlas --start`; relative to the job file; the job's key holds their contents)
    design:   seed, generations, popsize, target_model, study, compare_gaits, swing_study,
              units (model = "pantograph")
    optimize: minimize = "cost_of_transport" (or maximize), free = ["alpha_0"],
              bound = { alpha_0 = [-0.1, 0.1] }, constraint = ["l_thrust<=0.5"], max_iter,
              hessian; a sweep over a fix gives optimum-versus-speed curves

A job's optional fields and their defaults are those of its command's dataclass in jobs.py,
shared with the command line: a job runs the same recipe as the equivalent command.

Everything is validated before anything runs; an error names the job and the field. Each
expanded job has a content hash; its result goes to DIR/jobs/<index>-<name>-<hash>.json (an
orbit file for solve, a branch file for continue, a summary for atlas/design, whose other files
go to a directory beside it), written atomically (by local workers without an fsync each: the
batch syncs their file system once at the end); a solve's result is an orbit file (plus the
job and its status), a continue's a branch file. DIR/summary.json lists every job with its
status, time and error, rewritten atomically as jobs finish (at most once a second) and at the
end. Running the same command again skips the jobs whose result file exists, so a crashed or
killed batch resumes; a lock file keeps two batches out of one directory. Workers load
compiled models from the cache by hash: nothing compiled crosses a process boundary, only the
job's plain data.
"""
from __future__ import annotations

import dataclasses
import fcntl
import functools
import gc
import hashlib
import itertools
import json
import math
import os
import time
import tomllib
from pathlib import Path
from typing import Any

from .errors import ModelError, SlipgenError
from . import jobs as recipes

COMMANDS = ("solve", "continue", "atlas", "design", "optimize")
COMMON = {"command", "model", "gait", "fix", "set", "control", "sweep", "timeout", "name"}
EXTRA = {c: set(recipes.option_fields(c)) | ({"from", "to"} if c == "continue" else set())
         | ({"minimize", "maximize", "free", "bound", "constraint"} if c == "optimize"
            else set()) | ({"start"} if c == "atlas" else set())
         for c in COMMANDS}
TYPES = {k: t for c in COMMANDS for k, t in recipes.option_fields(c).items()}
INT_FIELDS = {k for k, t in TYPES.items() if t == "int"}
FLOAT_FIELDS = {k for k, t in TYPES.items() if t == "float"} | {"timeout"}
# float fields whose declared range starts at 0 inclusive (ds_near = 0: no cap); the others
# must be positive
NONNEGATIVE = {f.name for c in COMMANDS for f in dataclasses.fields(recipes.DEFAULTS[c])
               if f.metadata.get("lo") == 0 and not f.metadata.get("open_lo")}
BOOL_FIELDS = {k for k, t in TYPES.items() if t == "bool"}
STR_FIELDS = {k for k, t in TYPES.items() if t == "str"}


class JobFileError(SlipgenError):
    """A job file that cannot run; names the job and the field."""


@dataclasses.dataclass
class Job:
    index: int
    spec: dict

    @functools.cached_property
    def key(self) -> str:
        h = hashlib.sha256(json.dumps(self.spec, sort_keys=True).encode())
        for f in self.spec.get("start") or []:     # an edited start orbit is another job
            h.update(Path(f).read_bytes())
        return h.hexdigest()[:12]

    @property
    def label(self) -> str:
        s = self.spec
        name = s.get("name") or "-".join(str(v) for v in (s["command"], s["model"],
                                                          s.get("gait")) if v)
        return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)

    @property
    def filename(self) -> str:
        return f"{self.index:04d}-{self.label}-{self.key}.json"

    def describe(self) -> str:
        s = self.spec
        parts = [f"{k}={v}" for k in ("fix", "set", "control") for v in [s.get(k)] if v]
        return f"{s['command']} {s['model']} {s.get('gait') or ''} " + " ".join(parts)


# -- parsing and validation ---------------------------------------------------------------------

def load_jobs(path: str | Path) -> list[Job]:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise JobFileError(f"no such job file: {path}") from None
    except tomllib.TOMLDecodeError as e:
        raise JobFileError(f"{path}: not valid TOML ({e})") from None
    unknown = set(data) - {"jobs", "defaults"}
    if unknown:
        raise JobFileError(f"{path}: unknown top-level key(s) {', '.join(sorted(unknown))}")
    raw = data.get("jobs")
    if not isinstance(raw, list) or not raw:
        raise JobFileError(f"{path}: no [[jobs]]")
    defaults = data.get("defaults", {})
    jobs: list[Job] = []
    for n, spec in enumerate(raw, start=1):
        if not isinstance(spec, dict):
            raise JobFileError(f"job {n}: not a table")
        spec = {**defaults, **spec}
        for expanded in _expand(n, spec):
            if isinstance(expanded.get("start"), list):     # a sweep's values included
                expanded["start"] = [str((path.parent / f).resolve()) if isinstance(f, str)
                                     else f for f in expanded["start"]]
            _validate(n, expanded)
            jobs.append(Job(len(jobs) + 1, expanded))
    keys = [j.key for j in jobs]
    dup = {k for k in keys if keys.count(k) > 1}
    if dup:
        first = next(j for j in jobs if j.key in dup)
        raise JobFileError(f"job {first.index} ({first.describe()}) appears more than once")
    check_fix_counts(jobs)
    return jobs


def check_fix_counts(jobs: list[Job]) -> None:
    """Every solve job that names its fixes, and every continue job (its fixes and the
    quantity it follows), gives as many as its gait takes (orbit.fix_count_check), before any
    job runs: each model named is compiled, or loaded from the cache, for it (a local batch
    does so anyway before forking its workers). A model that does not compile is left to its
    jobs to report."""
    from .codegen import compile_model, open_model
    from .orbit import fix_count_check

    checked, compiled = set(), {}
    for j in jobs:
        s = j.spec
        if s["command"] not in ("solve", "continue") or not (s.get("fix") or "from" in s):
            continue
        m = open_model(s["model"])
        names, free = list(s.get("fix") or {}), ()
        if s["command"] == "continue":
            q = next(iter(s["from"]))       # not also a fix (_validate)
            names.append(q)
            free = (q,) if q in m.param_names and q not in m.control_names else ()
        key = (s["model"], s["gait"], tuple(names), free)
        if key in checked:
            continue
        checked.add(key)
        if s["model"] not in compiled:
            try:
                compiled[s["model"]] = compile_model(m)
            except SlipgenError:
                compiled[s["model"]] = None
        if compiled[s["model"]] is None:
            continue
        try:
            fix_count_check(compiled[s["model"]], s["gait"], names, free)
        except ModelError as e:
            also = " (the quantity continued counts as one)" if s["command"] == "continue" \
                else ""
            raise JobFileError(f"job {j.index} ({j.describe().strip()}): field fix: {e}{also}") \
                from None


def _expand(n: int, spec: dict) -> list[dict]:
    sweep = spec.pop("sweep", None)
    if not sweep:
        return [spec]
    if not isinstance(sweep, dict):
        raise JobFileError(f"job {n}: field sweep must be a table of lists")
    names, values = [], []
    for k, v in sweep.items():
        if not isinstance(v, list) or not v:
            raise JobFileError(f"job {n}: field sweep.{k} must be a non-empty list")
        names.append(k)
        values.append(v)
    out = []
    for combo in itertools.product(*values):
        s = json.loads(json.dumps(spec))
        for k, v in zip(names, combo):
            if "." in k:
                table, field = k.split(".", 1)
                if table not in ("fix", "set", "control", "from", "to"):
                    raise JobFileError(f"job {n}: field sweep.{k}: unknown table {table!r}")
                s.setdefault(table, {})
                s[table][field] = v
            else:
                s[k] = v
        out.append(s)
    return out


def _validate(n: int, s: dict) -> None:
    from .codegen import open_model as load_model

    def fail(field, msg):
        raise JobFileError(f"job {n} ({s.get('command', '?')} {s.get('model', '?')}): "
                           f"field {field}: {msg}")

    cmd = s.get("command")
    if cmd not in COMMANDS:
        fail("command", f"{cmd!r} is not one of {', '.join(COMMANDS)}")
    allowed = COMMON | EXTRA[cmd]
    for k in s:
        if k not in allowed:
            fail(k, f"unknown for command {cmd} (allowed: {', '.join(sorted(allowed))})")
    if not isinstance(s.get("model"), str):
        fail("model", "missing or not a string")
    try:
        m = load_model(s["model"])
    except ModelError as e:
        fail("model", str(e))
    if cmd == "design":
        if m.name != "pantograph":
            fail("model", "design is for the pantograph")
    else:
        g = s.get("gait")
        if g is None and cmd != "atlas":
            fail("gait", "missing")
        if g is not None and g not in m.gaits:
            fail("gait", f"unknown gait {g!r}; known: {', '.join(m.gaits)}")
    free = s.get("free") if cmd == "optimize" and isinstance(s.get("free"), list) else []
    fixes = set(recipes.fixable(m, free))
    continued = set(recipes.fixable(m, m.param_names))      # continue frees its parameter
    for table, names in (("fix", fixes), ("set", set(m.param_names) - set(m.control_names)),
                         ("control", set(m.control_names)), ("from", continued),
                         ("to", continued)):
        v = s.get(table)
        if v is None:
            continue
        if not isinstance(v, dict):
            fail(table, "must be a table of NAME = number")
        for k, x in v.items():
            if k not in names:
                what = ("a parameter, not fixable here (give it in set, or continue in it)"
                        if table == "fix" and k in m.param_names else
                        "not on the apex section" if k in m.state_names else "unknown name")
                fail(f"{table}.{k}", f"{what}; allowed: {', '.join(sorted(names))}")
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                fail(f"{table}.{k}", f"must be a number, got {type(x).__name__}")
            if not math.isfinite(x):
                fail(f"{table}.{k}", f"must be a finite number, got {x!r}")
    if cmd == "continue":
        for t in ("from", "to"):
            if not s.get(t) or len(s[t]) != 1:
                fail(t, "must name exactly one quantity, e.g. { y = 1.1 }")
        if set(s["from"]) != set(s["to"]):
            fail("to", "must name the same quantity as from")
        q = next(iter(s["from"]))
        if q in (s.get("fix") or {}):
            fail(f"fix.{q}", f"{q} is the quantity continued (from, to); it cannot also be "
                             f"fixed")
    for k in INT_FIELDS & set(s):
        if isinstance(s[k], bool) or not isinstance(s[k], int) or s[k] < 0:
            fail(k, f"must be a non-negative integer, got {s[k]!r}")
    for k in FLOAT_FIELDS & set(s):
        zero_ok = k in NONNEGATIVE
        if isinstance(s[k], bool) or not isinstance(s[k], (int, float)) or \
                not math.isfinite(s[k]) or s[k] < 0 or (s[k] == 0 and not zero_ok):
            fail(k, f"must be a {'non-negative' if zero_ok else 'positive'} number, "
                    f"got {s[k]!r}")
    for k in BOOL_FIELDS & set(s):
        if not isinstance(s[k], bool):
            fail(k, "must be true or false")
    for k in STR_FIELDS & set(s):
        if not isinstance(s[k], str):
            fail(k, f"must be a string, got {s[k]!r}")
    if cmd == "optimize":
        _validate_optimize(s, m, fail)
    if "start" in s:
        _start_orbits(s, m, fail)
    for k in ("set", "control"):
        for name, val in (s.get(k) or {}).items():
            try:
                m.param_vector({name: val})
            except ModelError as e:
                fail(f"{k}.{name}", str(e))
    try:
        recipes.check_params(m, {**(s.get("set") or {}), **(s.get("control") or {})})
    except ModelError as e:
        fail("set", str(e))
    try:
        recipes.options(cmd, s)         # every option within its range
    except recipes.OptionError as e:
        fail(e.field, str(e))


def _start_orbits(s: dict, m, fail=None) -> list:
    """An atlas job's start = [orbit files]: each an orbit of the job's model; the model
    has a forward speed to continue them in."""
    from .orbit import Orbit

    def bad(msg):
        if fail is None:
            raise ModelError(f"start: {msg}")
        fail("start", msg)

    files = s["start"]
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        bad("must be a list of orbit file names")
    if files and m.role("forward_rate") is None:
        bad(f"model {m.name} has no forward speed to continue in")
    out = []
    for f in files:
        try:
            out.append(Orbit.read(f, m))
        except (OSError, SlipgenError) as e:
            bad(str(e))
    return out


def _validate_optimize(s: dict, m, fail) -> None:
    """An optimize job: minimize or maximize = "QUANTITY", free = [names], bound = { NAME =
    [lo, hi] }, constraint = ["QUANTITY<=V", ...], as the command's options."""
    from .optimize import check_quantity, parse_constraint

    if ("minimize" in s) == ("maximize" in s):
        fail("minimize", "give exactly one of minimize or maximize")
    free = s.get("free", [])
    if not isinstance(free, list) or not all(isinstance(f, str) for f in free):
        fail("free", "must be a list of parameter names")
    for i, f in enumerate(free):
        if f not in m.param_names:
            fail(f"free.{f}", f"not a parameter of {m.name}")
        if f in free[:i]:
            fail(f"free.{f}", "given more than once")
    for k in ("minimize", "maximize"):
        if k in s:
            if not isinstance(s[k], str):
                fail(k, "must be a quantity name")
            try:
                check_quantity(m, s[k], list(m.control_names) + free)
            except ModelError as e:
                fail(k, str(e))
    for name, b in (s.get("bound") or {}).items():
        if not (isinstance(b, list) and len(b) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in b)):
            fail(f"bound.{name}", "must be [lo, hi]")
        if b[0] > b[1]:
            fail(f"bound.{name}", f"infeasible (lower {b[0]} > upper {b[1]})")
    cons = s.get("constraint", [])
    if not isinstance(cons, list):
        fail("constraint", "must be a list of strings like \"l_thrust<=0.5\"")
    for c in cons:
        try:
            parse_constraint(str(c))
        except ModelError as e:
            fail("constraint", str(e))


# -- running one job ------------------------------------------------------------------------------

def run_job(spec: dict, result_path: str, durable: bool = True) -> dict:
    """Run one job in this process; write its result atomically (durable: fsynced before
    the rename; else the batch makes its results durable at the end, _flush); return its
    status record."""
    from .deadline import JobTimeout, limit
    from .io import write_json

    t0 = time.perf_counter()
    rec: dict[str, Any] = {"status": "done", "error": None, "result": Path(result_path).name}
    try:
        with limit(spec.get("timeout")):
            data = _execute(spec, Path(result_path))
        write_json(result_path, {**data, "job": spec, "status": "done"}, durable=durable)
    except JobTimeout as e:
        rec.update(status="timeout", error=str(e), result=None)
    except SlipgenError as e:
        rec.update(status="failed", error=str(e), result=None)
    except Exception as e:  # a job's unexpected failure is recorded, the batch goes on
        rec.update(status="failed", error=f"{type(e).__name__}: {e}", result=None)
    rec["time_s"] = time.perf_counter() - t0
    return rec


def _execute(spec: dict, result_path: Path) -> dict:
    from .codegen import compile_model, open_model

    m = open_model(spec["model"])
    cm = compile_model(m)
    cmd = spec["command"]
    params = {**(spec.get("set") or {}), **(spec.get("control") or {})}
    opts = recipes.options(cmd, spec)
    if cmd == "solve":
        orbit = recipes.solve(cm, spec["gait"], spec.get("fix") or None, params, opts=opts)
        return orbit.to_dict()          # the result file is an orbit file (slipgen floquet F)
    if cmd == "continue":
        (q, a), = spec["from"].items()
        # a branch file (one branch) or a branches file, as `slipgen continue --out`
        return recipes.continue_(cm, spec["gait"], q, a, spec["to"][q], spec.get("fix") or {},
                                 params, opts=opts)[1]
    if cmd == "optimize":
        from .optimize import parse_constraint

        sense = "minimize" if "minimize" in spec else "maximize"
        return recipes.optimize(cm, spec["gait"], spec[sense], sense, spec.get("free", []),
                                [spec.get("fix") or {}],
                                {k: tuple(v) for k, v in (spec.get("bound") or {}).items()},
                                [parse_constraint(c) for c in spec.get("constraint", [])],
                                params, opts=opts)[0]  # an orbit file with "optimization"
    out_dir = result_path.with_suffix("")
    tmp = out_dir.with_name(out_dir.name + ".partial")
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    if cmd == "atlas":
        seeds = _start_orbits(spec, m) if spec.get("start") else []
        info = recipes.atlas(cm, spec.get("gait"), tmp, opts, seeds=tuple(seeds))
    else:
        info = recipes.design(tmp, opts)
    shutil.rmtree(out_dir, ignore_errors=True)
    os.replace(tmp, out_dir)
    info["directory"] = str(out_dir)
    return {"summary": info}


# -- the batch --------------------------------------------------------------------------------

class BatchLock:
    def __init__(self, directory: Path):
        self.path = directory / ".batch.lock"
        self.fd = None

    def __enter__(self):
        self.fd = open(self.path, "w")
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fd.close()
            raise SlipgenError(f"another batch is running in {self.path.parent}") from None
        return self

    def __exit__(self, *exc):
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        self.fd.close()


def _finished(path: Path) -> bool:
    try:
        return json.loads(path.read_text()).get("status") == "done"
    except (OSError, ValueError):
        return False


def run_batch(jobs: list[Job], out: Path, workers: int | None = None,
              scheduler: str | None = None, progress: bool = True) -> dict:
    """Run every job not finished before; return the summary (also written to summary.json)."""
    from .io import write_json

    out.mkdir(parents=True, exist_ok=True)
    (out / "jobs").mkdir(exist_ok=True)
    with BatchLock(out):
        # a batch killed while writing leaves write_json's temporary files (".NAME.json.XXX");
        # the lock guarantees no one else is writing here
        for stale in (out / "jobs").glob(".*.json.*"):
            stale.unlink(missing_ok=True)
        records: dict[int, dict] = {}
        todo = []
        for j in jobs:
            path = out / "jobs" / j.filename
            base = {"index": j.index, "job": j.describe(), "key": j.key, "spec": j.spec}
            if _finished(path):
                records[j.index] = {**base, "status": "done", "skipped": True,
                                    "result": j.filename, "error": None, "time_s": 0.0}
            else:
                todo.append((j, path, base))

        last_save = 0.0

        def save(force: bool = True):
            # the summary is progress for people and tools; results are the job files, so
            # while jobs finish it is rewritten at most once a second (on 2 cores the
            # rewrites took CPU from the workers)
            nonlocal last_save
            now = time.monotonic()
            if not force and now - last_save < 1.0:
                return
            last_save = now
            rows = [records[k] for k in sorted(records)]
            pending = [{"index": j.index, "job": j.describe(), "key": j.key, "status": "pending"}
                       for j, _, _ in todo if j.index not in records]
            write_json(out / "summary.json", {
                "schema": "slipgen.batch/1", "jobs": sorted(rows + pending,
                                                            key=lambda r: r["index"]),
                "counts": _counts(records, len(jobs))}, durable=False)

        save()
        bar = None
        if progress and todo:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), desc="jobs", unit="job",
                       file=__import__("sys").stderr)

        def done(j, base, rec):
            records[j.index] = {**base, **rec}
            save(force=False)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(failed=sum(r["status"] != "done" for r in records.values()))

        timing = {}
        try:
            if scheduler:
                t0 = time.perf_counter()
                _run_dask(todo, scheduler, done)
                timing["jobs_s"] = time.perf_counter() - t0
            else:
                _run_local(todo, workers or os.cpu_count() or 1, done, timing)
        except KeyboardInterrupt:
            if bar is not None:
                bar.close()
            for j, path, base in todo:      # results of a chunk cut short are on disk
                if j.index not in records and _finished(path):
                    records[j.index] = {**base, "status": "done", "error": None,
                                        "result": j.filename, "time_s": None}
            save()          # what finished is recorded; the rest stays pending for a resume
            raise
        if bar is not None:
            bar.close()
        save()
        summary = json.loads((out / "summary.json").read_text())
        summary["timing"] = timing
        return summary


def _counts(records, total):
    c = {"total": total, "done": 0, "failed": 0, "timeout": 0, "skipped": 0}
    for r in records.values():
        c[r["status"]] = c.get(r["status"], 0) + 1
        if r.get("skipped"):
            c["skipped"] += 1
    return c


def _prewarm(todo) -> None:
    """Load each model and build each gait's shooting functions once, before forking: the
    workers inherit them (fork copies memory; nothing is pickled)."""
    from .codegen import compile_model, open_model as load_model

    seen = set()
    for j, _, _ in todo:
        s = j.spec
        key = (s["model"], s.get("gait"))
        if key in seen or s["command"] not in ("solve", "continue"):
            continue
        seen.add(key)
        try:
            # the stride-map Jacobian function and the re-simulation's phase flows
            recipes.solve(compile_model(load_model(s["model"])), s["gait"])
        except SlipgenError:
            pass   # the job itself will report what is wrong


def run_chunk(items: list[tuple[dict, str]], durable: bool = True) -> list[dict]:
    """run_job for each (spec, result path) of a chunk, in order, in this process."""
    return [run_job(spec, path, durable) for spec, path in items]


def _flush(directory: Path) -> None:
    """Make the results written without fsync durable: one syncfs of their file system
    (Linux), else os.sync(). An fsync per result made the two workers of a 2-core machine
    wait for each other's journal commits (2 of a job's 19 ms); a result lost to a power
    failure before this is a file that is missing or does not parse as a finished job, which
    a resumed batch runs again."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fd = os.open(directory, os.O_RDONLY)
        try:
            if libc.syncfs(fd) == 0:
                return
        finally:
            os.close(fd)
    except (OSError, AttributeError):
        pass
    os.sync()


def _chunks(todo, workers: int) -> list[list]:
    """Consecutive chunks of the jobs in decreasing sizes, each a 1 / (2 workers) share of the
    jobs not yet given out (guided self-scheduling; at most 16 jobs each): one submission per
    job costs the parent a round trip per result, which on 2 cores competes with the workers,
    while the last chunks, single jobs, keep the workers' ends level."""
    out, i = [], 0
    while i < len(todo):
        size = max(1, min(16, (len(todo) - i) // (2 * workers)))
        out.append(todo[i:i + size])
        i += size
    return out


def _die_with_parent(parent: int) -> None:
    """Make this worker end when the batch's parent process ends, however it ends (kill -9
    included): the kernel's parent-death signal where there is one (Linux), else a thread
    watching the parent's pid. A worker outliving its parent would hold the directory's lock
    (inherited at fork) and could write results a resumed batch is writing too."""
    import signal
    import threading

    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
            if os.getppid() != parent:       # the parent ended before the call
                os.kill(os.getpid(), signal.SIGKILL)
            return
    except (OSError, AttributeError):
        pass

    def watch():
        while os.getppid() == parent:
            time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, daemon=True).start()


def worker_init(parent: int) -> None:
    import signal

    # Ctrl-C reaches the whole process group: the parent alone handles it (and ends us)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)


def _run_local(todo, workers: int, done, timing: dict) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing as mp

    if not todo:
        return
    t0 = time.perf_counter()
    _prewarm(todo)
    t1 = time.perf_counter()
    timing["warmup_s"] = t1 - t0
    ctx = mp.get_context("fork")
    # the prewarmed objects leave the collector's view: its passes in the workers would touch
    # (and so copy) every page they share with this process
    gc.freeze()
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                               initializer=worker_init, initargs=(os.getpid(),))
    try:
        futs = {pool.submit(run_chunk, [(j.spec, str(path)) for j, path, _ in chunk], False):
                chunk for chunk in _chunks(todo, workers)}
        for f in as_completed(futs):
            chunk = futs[f]
            try:
                recs = f.result()
            except Exception as e:   # a worker that died (killed, out of memory)
                recs = [{"status": "done", "error": None, "result": path.name, "time_s": None}
                        if _finished(path) else
                        {"status": "failed", "error": f"worker died: {e}", "time_s": None,
                         "result": None} for _, path, _ in chunk]
            for (j, _, base), rec in zip(chunk, recs):
                done(j, base, rec)
        timing["jobs_s"] = time.perf_counter() - t1    # to the last result (no teardown)
        pool.shutdown(wait=True)
        t2 = time.perf_counter()
        _flush(todo[0][1].parent)
        timing["flush_s"] = time.perf_counter() - t2
    except BaseException:
        # interrupted (Ctrl-C) or failing: end the workers now rather than after their jobs
        pool.shutdown(wait=False, cancel_futures=True)
        for child in mp.active_children():
            child.terminate()
        for child in mp.active_children():
            child.join(5)
        raise
    finally:
        gc.unfreeze()


def _run_dask(todo, address: str, done) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise SlipgenError("--scheduler needs dask.distributed (pip install distributed)"
                           ) from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as e:
        raise SlipgenError(f"cannot reach the dask scheduler at {address}: {e}") from None
    try:
        futs = {}
        for j, path, base in todo:
            f = client.submit(run_job, j.spec, str(path.resolve()), pure=False, key=f"job-{j.key}")
            futs[f] = (j, base)
        for f in as_completed(list(futs)):
            j, base = futs[f]
            try:
                rec = f.result()
            except Exception as e:
                rec = {"status": "failed", "error": f"worker failed: {e}", "time_s": None,
                       "result": None}
            done(j, base, rec)
    finally:
        client.close()
