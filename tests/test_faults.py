"""Faults and bad input through the real command line (issue 16).

Every case runs `python -m slipgen.cli ...` in an empty working directory and checks the exit
status (0 ok, 1 a computation failed, 2 bad input), one line on stderr, no traceback, and that
nothing is left behind: no result, no partial or temporary file, in the working directory or
beside the inputs. Then: NAME=V strings and numbers never give a traceback (hypothesis); a
corrupt model, phase-flow or step library is rebuilt; `generate` then `solve` compiles
nothing; a batch whose parent is killed alone (SIGKILL) or interrupted (Ctrl-C) leaves no
worker behind and resumes with every job exactly once; a failing job does not poison its
worker.
"""
import hashlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from slipgen.cli import main

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "slipgen.cli"]
SOLVES = """
[[jobs]]
command = "solve"
model = "nc_hopper"
gait = "HP"
[jobs.sweep]
"fix.y" = [{ys}]
"""


def listing(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Input files: a good orbit, broken orbit files, a file to put paths under, model files,
    job files."""
    from slipgen import jobs
    from slipgen.codegen import compile_model
    from slipgen.io import write_json
    from slipgen.model import load_model

    d = tmp_path_factory.mktemp("inputs")
    orbit = jobs.solve(compile_model(load_model("nc_hopper")), "HP", {"y": 1.5}).to_dict()
    write_json(d / "orbit.json", orbit)
    write_json(d / "list.json", [orbit])
    write_json(d / "short.json", {**orbit, "unknowns": orbit["unknowns"][:-3]})
    write_json(d / "swapped.json", {**orbit, "model": "nc_biped"})
    write_json(d / "nan_apex.json", {**orbit, "apex": {**orbit["apex"], "y": "high"}})
    write_json(d / "edited.json", {**orbit, "unknowns": [u * 1.05 for u in orbit["unknowns"]]})
    write_json(d / "other_b.json", {**orbit, "params": {**orbit["params"], "b_l": 0.3}})
    (d / "notjson.json").write_text("{ not json")
    (d / "afile").write_text("a file, not a directory\n")
    (d / "models").mkdir()
    (d / "models" / "good_slip.py").write_text((ROOT / "models" / "slip.py").read_text()
                                               .replace('Template("slip"',
                                                        'Template("good_slip"'))
    (d / "models" / "bad.py").write_text("from slipgen.model import Template\nmodel = (\n")
    (d / "models" / "cart_hop.py").write_text(CART_HOP)
    (d / "broken.py").write_text("from slipgen.model import Template\nmodel = Template('b', "
                                 "'x')\nx, y = model.coordinates('x y')\nmodel.point_mass('b', "
                                 "1, (x, y + zz))\n")
    (d / "bad.toml").write_text("[[jobs]\ncommand = 'solve'\n")
    (d / "nan.toml").write_text(SOLVES.format(ys="nan"))
    (d / "failing.toml").write_text(SOLVES.format(ys="100.0, 1.5"))
    return d


# a hopper whose foot is placed by Cartesian offsets (u, v): its leg length sqrt(u^2 + v^2)
# is zero at an apex that leaves them out
CART_HOP = '''from sympy import sqrt
from slipgen.model import Template
model = Template("cart_hop", "foot at (x + u, y + v)")
x, y, u, v = model.coordinates("x y u v")
model.set_gravity(model.parameter("g", 1.0, "g", "gravity"))
model.point_mass("body", 0.9, (x, y))
foot = model.point_mass("foot", 0.1, (x + u, y + v))
model.leg("leg", foot=foot, hip=(x, y))
model.spring("leg_spring", 10, sqrt(u**2 + v**2), rest=1)
model.gait("HP", "hop")
'''

I = "{I}"      # placeholder for the inputs directory in the table below

# (arguments, exit status, text on stderr, text on stdout or None)
CASES = [
    # names and NAME=V syntax (these worked before issue 16: kept from regressing)
    (["show", "nc_hoper"], 2, "known models:", None),
    (["simulate", "nc_hopper", "--set", "k_q=3", "--apex", "y=1.2"], 2, "unknown parameter 'k_q'",
     None),
    (["simulate", "nc_hopper", "--apex", "zz=1"], 2, "unknown state 'zz'", None),
    (["simulate", "nc_hopper", "--apex", "y=abc"], 2, "not a number", None),
    (["simulate", "nc_hopper", "--apex", "y"], 2, "expected NAME=VALUE", None),
    (["simulate", "nc_hopper", "--apex", "=1"], 2, "no name before '='", None),
    (["simulate", "nc_hopper", "--apex", "y=0.5"], 2, "invalid start: the foot of the leg", None),
    (["simulate", "nc_hopper", "--set", "m_b=-1", "--apex", "y=1.2"], 2, "below its lower bound",
     None),
    (["solve", "nc_hopper", "--gait", "G9"], 2, "unknown gait 'G9'", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "q=1"], 2, "cannot fix 'q'", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "m_b=0.9"], 2,
     "cannot fix 'm_b': a parameter of nc_hopper, set with --set", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "dy=0"], 2,
     "cannot fix 'dy': not on the apex section", None),
    (["show", f"{I}/broken.py"], 2, "NameError", None),
    (["batch", f"{I}/bad.toml", "--out", "b"], 2, "not valid TOML", None),
    (["floquet", "/nonexistent/orbit.json"], 2, "no such file", None),
    (["floquet", f"{I}/notjson.json"], 2, "not valid JSON", None),
    # values (item 6)
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=nan"], 2,
     "'y' is not a finite number: nan", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=inf"], 2,
     "'y' is not a finite number: inf", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--set", "k_l=nan"], 2,
     "'k_l' is not a finite number", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--set", "m_b=0"], 2,
     "mass of body is 0", None),
    (["simulate", "nc_hopper", "--apex", "y=1.3", "--set", "m_f=0"], 2, "mass of foot is 0",
     None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5,dx=1"], 2, "needs exactly 1 --fix",
     None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=nan"], 2,
     "--to: value of 'y' is not a finite number", None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=2", "--ds", "0"],
     2, "--ds: must be > 0", None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=2", "--ds", "-1"],
     2, "--ds: must be > 0", None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=2", "--ds-max",
      "0"], 2, "--ds-max: must be > 0", None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=2", "--ds",
      "nan"], 2, "not a finite number", None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "dx=2"], 2,
     "with the same NAME", None),
    (["atlas", "nc_hopper", "--y-min", "3", "--y-max", "2", "--out", "a"], 2,
     "--y-max: must exceed y_min", None),
    (["simulate", "nc_hopper", "--apex", "y=1.3", "--tol", "0"], 2, "is not positive", None),
    (["floquet", f"{I}/orbit.json", "--step", "nan"], 2, "not a finite number", None),
    (["batch", f"{I}/nan.toml", "--out", "b"], 2, "field fix.y: must be a finite number", None),
    # orbit files (item 6)
    (["floquet", f"{I}/list.json"], 2, "not an orbit file (a JSON list", None),
    (["floquet", f"{I}/short.json"], 2, "unknowns, but gait HP of nc_hopper", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.6", "--seed", f"{I}/short.json"], 2,
     "unknowns, but gait HP", None),
    (["floquet", f"{I}/swapped.json"], 2, "do not match model nc_biped", None),
    (["floquet", f"{I}/nan_apex.json"], 2, "field 'apex' must be an object of finite", None),
    # a record that does not solve its shooting equations is refused, not analysed
    (["floquet", f"{I}/edited.json"], 1, "is not a periodic orbit of nc_hopper HP: shooting "
     "residual", None),
    (["floquet", f"{I}/other_b.json"], 1, "is not a periodic orbit", None),
    (["optimize", "nc_hopper", "--gait", "G2", "--minimize", "cost_of_transport", "--free",
      "alpha_0,alpha_0", "--fix", "dx=2"], 2, "--free alpha_0: given more than once", None),
    # a design target that has no swing eigenfrequencies, or is not a one-legged SLIP
    (["design", "pantograph", "--target-model", "slip", "--out", "d"], 2,
     "target model slip: its leg angle and length carry no mass", None),
    (["design", "pantograph", "--target-model", "extended_slip_biped", "--out", "d"], 2,
     "the targets need a one-legged SLIP", None),
    (["solve", "nc_biped", "--gait", "HP", "--fix", "y=1.5", "--seed", f"{I}/orbit.json"], 2,
     "of model nc_hopper, not nc_biped", None),
    (["simulate", "nc_biped", "--orbit", f"{I}/orbit.json"], 2, "not nc_biped", None),
    # output paths, before any work (item 5)
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--out", f"{I}/afile/o.json"], 2,
     "cannot write: {I}/afile is a file, not a directory", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--out",
      "/proc/slipgen-test/o.json"], 2, "cannot write in /proc", None),
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--out", "."], 2,
     "is a directory", None),
    (["simulate", "nc_hopper", "--apex", "y=1.3", "--plot", "x.xyz"], 2, "cannot write .xyz",
     None),
    (["simulate", "nc_hopper", "--apex", "y=1.3", "--animate", "x.mp4"], 2, "cannot write .mp4",
     None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=2", "--plot",
      "b.xyz"], 2, "cannot write .xyz", None),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=2", "--out",
      f"{I}/afile/b.json"], 2, "is a file, not a directory", None),
    (["atlas", "nc_hopper", "--out", f"{I}/afile"], 2, "exists and is not a directory", None),
    (["design", "pantograph", "--out", f"{I}/afile/d"], 2, "is a file, not a directory", None),
    (["batch", f"{I}/failing.toml", "--out", f"{I}/afile"], 2, "not a directory", None),
    # models directories (item 7)
    (["models", "--models-dir", "/nonexistent/models"], 2, "no such directory", None),
    (["solve", "nc_hopper", "--gait", "HP", "--models-dir", "/nonexistent/models"], 2,
     "no such directory", None),
    (["models", "--models-dir", f"{I}/models"], 0, "bad.py: SyntaxError", "good_slip "),
    (["solve", "cart_hop", "--gait", "HP", "--apex", "y=1.4", "--models-dir", f"{I}/models"], 1,
     "invalid start: leg leg has length 0", None),
    # computations that fail: exit 1, the reason, nothing written (items 6, 8)
    (["solve", "nc_hopper", "--gait", "HP", "--fix", "y=100", "--out", "o.json"], 1,
     "did not converge", None),
    (["simulate", "nc_hopper", "--apex", "y=1.3", "--control", "l_thrust=0.07", "--strides",
      "10", "--plot", "s.png"], 1, "stride 5: no LO_leg event", "stride 4:"),
    # a later phase that cannot start names the stride, the phase, the event and the time
    # (item 10), and is a failed computation, not an invalid start state
    (["simulate", "nc_hopper", "--apex", "y=1.05", "--control", "l_thrust=-0.3"], 1,
     "stride 1: phase 3 of hop (ending at LO) cannot start at t = 0.998", None),
    (["simulate", "slip", "--apex", "y=1.05,dx=2"], 1,
     "stride 1: phase 3 of hop (ending at Apex) cannot start at t = 0.326", None),
]


def _run(args, inputs: Path):
    args = [a.replace(I, str(inputs)) for a in args]
    before = listing(inputs)
    work = Path(tempfile.mkdtemp(prefix="slipgen-fault-"))
    try:
        try:
            r = subprocess.run(CLI + args, cwd=work, capture_output=True, text=True,
                               timeout=120)
        except subprocess.TimeoutExpired as e:       # bad input must fail at once
            r = subprocess.CompletedProcess(args, None, "", f"timed out: {e}")
        return r, listing(work), before, listing(inputs)
    finally:
        shutil.rmtree(work, ignore_errors=True)


@pytest.fixture(scope="module")
def results(inputs):
    """Every case, two at a time (each is a fresh process: start-up dominates)."""
    with ThreadPoolExecutor(2) as pool:
        futs = {i: pool.submit(_run, args, inputs) for i, (args, *_) in enumerate(CASES)}
        return {i: f.result() for i, f in futs.items()}


@pytest.mark.parametrize("case", range(len(CASES)),
                         ids=[" ".join(c[0])[:60] for c in CASES])
def test_command_line_fault(case, results, inputs):
    args, code, err_text, out_text = CASES[case]
    err_text = err_text.replace(I, str(inputs))
    r, left, before, after = results[case]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode == code, r.stderr
    assert len(lines) == 1 and err_text in lines[0], r.stderr
    if code == 2:
        assert r.stdout == ""
    if out_text is not None:
        assert out_text in r.stdout
    assert left == [], left                      # no result, no partial or temporary file
    assert after == before                       # nothing written beside the inputs


def test_simulate_reports_strides_before_failure_as_json(inputs):
    r, left, _, _ = _run(["simulate", "nc_hopper", "--apex", "y=1.3", "--control",
                          "l_thrust=0.07", "--strides", "10", "--json"], inputs)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    d = json.loads(r.stdout)
    assert len(d["strides"]) == 4 and d["failure"].startswith("stride 5:")
    # each stride simulated ends at an apex (vertical velocity zero) a little lower
    ys = [s["apex_end"]["y"] for s in d["strides"]]
    assert all(abs(s["apex_end"]["dy"]) < 1e-9 for s in d["strides"])
    assert all(b < a for a, b in zip([1.3] + ys, ys))


# -- property: NAME=V strings and numbers never give a traceback -------------------------------

from hypothesis import HealthCheck, event, given, settings, strategies as st   # noqa: E402

NAMES = st.sampled_from(["y", "dx", "l", "alpha", "k_l", "m_b", "m_f", "l_0", "g", "l_thrust",
                         "energy", "b_l", "zz", "", " y", "y ", "Y"])
PLAUSIBLE = st.floats(0.05, 3).map(lambda v: f"{v:.3g}")       # often a valid value
NUMBERS = st.one_of(
    PLAUSIBLE, PLAUSIBLE, PLAUSIBLE,
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(-3, 3).map(lambda v: f"{v:.3g}"),
    st.sampled_from(["", "abc", "1e999", "-0", "0x1p3", "1_000", "nan", "-inf", "1,", "=", "1=2"]))
PAIR = st.builds(lambda n, v: f"{n}={v}", NAMES, NUMBERS) | st.text(max_size=12)
PAIRS = st.lists(PAIR, min_size=1, max_size=2).map(",".join)


@st.composite
def command_lines(draw):
    cmd = draw(st.sampled_from(["simulate", "solve", "continue", "floquet", "atlas",
                                "optimize"]))
    base = {"simulate": ["simulate", "nc_hopper", "--strides", "1"],
            "solve": ["solve", "nc_hopper", "--gait", "HP", "--no-check"],
            "continue": ["continue", "nc_hopper", "--gait", "HP", "--max-points", "3",
                         "--quiet"],
            "floquet": ["floquet", "orbit.json"],
            "atlas": ["atlas", "nc_hopper", "--depth", "0", "--max-points", "2",
                      "--branch-points", "2", "--out", "atlas"],
            "optimize": ["optimize", "nc_hopper", "--gait", "G2", "--minimize", "l_thrust",
                         "--max-iter", "3"]}[cmd]
    args = list(base)
    if cmd in ("simulate", "solve", "continue", "optimize"):
        flags = {"simulate": ["--apex", "--set", "--control"], "solve": ["--fix", "--set"],
                 "continue": ["--fix", "--set"], "optimize": ["--fix", "--set"]}[cmd]
        for flag in draw(st.lists(st.sampled_from(flags), max_size=3)):
            args += [flag, draw(PAIRS)]
        if cmd == "continue":
            if draw(st.booleans()):
                q = draw(NAMES)
                args += ["--from", f"{q}={draw(NUMBERS)}", "--to", f"{q}={draw(NUMBERS)}"]
            else:
                args += ["--from", draw(PAIRS), "--to", draw(PAIRS)]
            args += ["--ds", draw(NUMBERS)]
    elif cmd == "floquet":
        args += ["--step", draw(NUMBERS)]
    else:
        args += ["--y-min", draw(NUMBERS), "--y-max", draw(NUMBERS), "--ds-max", draw(NUMBERS)]
    return args


PAIR_FLAGS = {"--apex", "--set", "--control", "--fix", "--from", "--to"}
NUMBER_FLAGS = {"--ds", "--ds-max", "--step", "--y-min", "--y-max"}


def _non_finite(args) -> bool:
    """Some value on the command line reads as a float that is not finite."""
    def bad(text):
        try:
            return not math.isfinite(float(text))
        except ValueError:
            return False

    for flag, value in zip(args, args[1:]):
        if flag in NUMBER_FLAGS and bad(value):
            return True
        if flag in PAIR_FLAGS and ";" not in value:
            if any(bad(item.split("=", 1)[1]) for item in value.split(",") if "=" in item):
                return True
    return False


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(args=command_lines())
def test_name_value_inputs_never_trace(args, inputs, capsys):
    work = Path(tempfile.mkdtemp(prefix="slipgen-prop-"))       # one per example
    old = os.getcwd()
    try:
        shutil.copy(inputs / "orbit.json", work / "orbit.json")
        os.chdir(work)
        code = main(args + ["--json"])      # any exception but the handled ones escapes here
        left = set(os.listdir(work))
    finally:
        os.chdir(old)
        shutil.rmtree(work, ignore_errors=True)
    out, err = capsys.readouterr()
    event(f"{args[0]}: exit {code}")
    assert code in (0, 1, 2), (args, code, err)
    if _non_finite(args):
        assert code == 2, (args, code, err)         # bad input, refused before any work
    if code:
        assert len(err.strip().splitlines()) == 1, err
    if code == 2:
        assert out == "" and left == {"orbit.json"}


# -- corrupt compiled libraries are rebuilt --------------------------------------------------------

def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _cli_env(cache: Path) -> dict:
    return {**os.environ, "SLIPGEN_CACHE_DIR": str(cache)}


SOLVE = ["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--json"]


def _files(d: Path) -> dict:
    return {p: (p.stat().st_mtime_ns, _sha(p)) for p in d.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A fresh cache after `slipgen generate nc_hopper`, and its files then."""
    d = tmp_path_factory.mktemp("cache")
    r = subprocess.run(CLI + ["generate", "nc_hopper"], env=_cli_env(d), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return d, _files(d)


@pytest.fixture(scope="module")
def cache(generated):
    """The generated cache and the reference result of SOLVE on it."""
    d, _ = generated
    r = subprocess.run(CLI + SOLVE, env=_cli_env(d), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return d, json.loads(r.stdout)


def test_generate_then_solve_compiles_nothing(generated):
    d, before = generated
    r = subprocess.run(CLI + ["solve", "nc_hopper", "--gait", "G2", "--fix", "dx=1.0"],
                       env=_cli_env(d), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run(CLI + SOLVE, env=_cli_env(d), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert _files(d) == before      # no library written, none rewritten


@pytest.mark.parametrize("kind,how", [("model", "truncate"), ("flow", "truncate"),
                                      ("flow", "overwrite"), ("steps", "truncate"),
                                      ("steps", "zero")])
def test_corrupt_library_is_rebuilt(cache, tmp_path, kind, how):
    src, ref = cache
    d = tmp_path / "cache"
    shutil.copytree(src, d)
    libs = sorted({"model": d.glob("*.so"), "flow": (d / "flow").glob("*.so"),
                   "steps": (d / "steps").glob("*.so")}[kind])
    assert libs
    good = {p: p.read_bytes() for p in libs}
    for p in libs:
        data = good[p]
        if how == "truncate":
            p.write_bytes(data[:len(data) // 3])
        elif how == "zero":
            p.write_bytes(data[:4096] + bytes(len(data) - 4096))
        else:                                     # another library of the same kind
            other = good[libs[(libs.index(p) + 1) % len(libs)]]
            p.write_bytes(other if other != data else data[::-1])
    r = subprocess.run(CLI + SOLVE, env=_cli_env(d), capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, (r.returncode, r.stderr)      # no bus error, no segfault
    res = json.loads(r.stdout)
    assert res["apex"] == pytest.approx(ref["apex"], abs=1e-10)
    assert sum(res["multipliers"], []) == pytest.approx(sum(ref["multipliers"], []), abs=1e-8)
    for p in libs:
        assert p.read_bytes() == good[p]          # rebuilt, identical to the first build


# -- batches: a failing job, a killed parent, an interrupt -----------------------------------------

def test_failing_job_between_good_ones_on_one_worker(tmp_path, compiled):
    from slipgen import jobs

    f = tmp_path / "jobs.toml"
    f.write_text(SOLVES.format(ys="2.0, 100.0, 1.5, 1.8"))
    out = tmp_path / "o"
    code = main(["batch", str(f), "--out", str(out), "--workers", "1", "--json"])
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert [r["status"] for r in s["jobs"]] == ["done", "failed", "done", "done"]
    cm = compiled("nc_hopper")
    for r in s["jobs"]:
        if r["status"] != "done":
            assert "did not converge" in r["error"]
            continue
        got = json.loads((out / "jobs" / r["result"]).read_text())
        alone = jobs.solve(cm, "HP", {"y": got["apex"]["y"]})
        assert got["controls"]["l_thrust"] == pytest.approx(alone.controls["l_thrust"],
                                                            abs=1e-9)
    assert oct((out / "summary.json").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def test_failed_solve_leaves_solver_usable(compiled):
    """In one process: a solve that fails (singular Jacobian far from any orbit) and then
    neighbouring solves that work alone."""
    from slipgen.errors import SolveError
    from slipgen.orbit import solve_gait

    cm = compiled("nc_hopper")
    a = solve_gait(cm, "HP", {"y": 2.0})
    with pytest.raises(SolveError):
        solve_gait(cm, "HP", {"y": 100.0})
    b = solve_gait(cm, "HP", {"y": 2.0})
    c = solve_gait(cm, "HP", {"y": 1.5})
    assert b.controls["l_thrust"] == pytest.approx(a.controls["l_thrust"], abs=1e-10)
    assert c.residual < 1e-10


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


def _children(pid: int) -> list[int]:
    r = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(x) for x in r.stdout.split()]


def _start_batch(tmp_path, n=120, workers=2):
    # enough jobs that the batch is still running when the test interrupts it (chunked
    # dispatch finished 30 warm 10 ms solves before the signal arrived)
    ys = [round(1.2 + 0.01 * k, 2) for k in range(n)]
    f = tmp_path / "jobs.toml"
    f.write_text(SOLVES.format(ys=", ".join(map(str, ys))))
    out = tmp_path / "o"
    cmd = CLI + ["batch", str(f), "--out", str(out), "--workers", str(workers), "--json"]
    # output to files: a worker outliving its parent would keep a pipe open forever
    proc = subprocess.Popen(cmd, stdout=open(tmp_path / "stdout", "w"),
                            stderr=open(tmp_path / "stderr", "w"), start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline:
        done = list((out / "jobs").glob("*.json")) if (out / "jobs").exists() else []
        if len(done) >= 3:
            break
        time.sleep(0.02)
    workers_ = _children(proc.pid)
    assert len(workers_) == workers
    return proc, cmd, out, ys, workers_


def _resume_and_check(cmd, out, ys, first):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["counts"]["done"] == len(ys) and s["counts"]["skipped"] == len(first)
    files = sorted(p.name for p in (out / "jobs").iterdir())
    assert len(files) == len(ys)                     # every job exactly once
    assert {p: (out / "jobs" / p).stat().st_mtime_ns for p in first} == first
    assert sorted(json.loads((out / "jobs" / p).read_text())["apex"]["y"] for p in files) == ys
    assert not [p for p in out.rglob("*") if p.name.startswith(".") and p.suffix != ".lock"]


def test_sigkill_of_batch_parent_alone_then_resume(tmp_path):
    proc, cmd, out, ys, workers = _start_batch(tmp_path)
    os.kill(proc.pid, signal.SIGKILL)               # the parent only, not its group
    proc.wait()
    deadline = time.time() + 10
    while any(_alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.05)
    orphans = [w for w in workers if _alive(w)]
    for w in orphans:
        os.kill(w, signal.SIGKILL)
    assert not orphans                               # no orphan holds the lock
    first = {p.name: p.stat().st_mtime_ns for p in (out / "jobs").glob("*.json")}
    assert 3 <= len(first) < len(ys)
    for p in (out / "jobs").glob("*.json"):
        json.loads(p.read_text())                    # every file written is whole
    _resume_and_check(cmd, out, ys, first)


def test_ctrl_c_on_batch_exits_130_quietly_then_resume(tmp_path):
    proc, cmd, out, ys, workers = _start_batch(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)               # what Ctrl-C in a terminal does
    proc.wait(timeout=60)
    err = (tmp_path / "stderr").read_text()
    assert proc.returncode == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert err.strip().splitlines()[-1] == "slipgen: aborted"
    assert not any(_alive(w) for w in workers)
    first = {p.name: p.stat().st_mtime_ns for p in (out / "jobs").glob("*.json")}
    s = json.loads((out / "summary.json").read_text())
    assert s["counts"]["done"] == len(first)        # the summary says what finished
    _resume_and_check(cmd, out, ys, first)


def test_result_files_follow_the_umask(tmp_path, capsys):
    out = tmp_path / "o.json"
    old = os.umask(0o022)
    try:
        assert main(["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--out",
                     str(out)]) == 0
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o644


def test_exit_statuses_in_help(capsys):
    for args in (["--help"], ["solve", "--help"], ["batch", "--help"]):
        with pytest.raises(SystemExit):
            from slipgen.cli import cli

            cli.main(args=args, prog_name="slipgen")
        text = " ".join(capsys.readouterr().out.split())
        assert "0 success, 1 a computation failed" in text and "2 bad input" in text \
            and "130 interrupted" in text
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "exit status 130" in readme and "exit status 2" in readme and \
        "exit status 1" in readme
