"""The warm path: a cached model's description stands in for its template (no sympy, no
execution of the model file), answers every numeric question as the template does, and is
renewed when the model file or a local module it imports changes; the library is rebuilt only
when the compiled declarations change."""
import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import MODEL_NAMES
from slipgen.codegen import CompiledModel, open_model
from slipgen.codegen.build import cached_description
from slipgen.errors import ModelError
from slipgen.model import Model, load_model
from slipgen.modelinfo import ROLES, ModelInfo, describe


TEST_MODELS = Path(__file__).parent / "models"


def _or_error(f, *args):
    try:
        return f(*args)
    except ModelError as e:
        return "error: " + str(e)


def _symmetry(m):
    s = m.leg_symmetry()
    return (s.name, list(s.perm), list(s.sign), dict(s.legs),
            [float(v) for v in s.apply(np.arange(1.0, m.nx + 1))])


def _answers(m, p):
    """Everything the numeric side asks of a model, as plain values."""
    legs = m.leg_names
    subsets = [list(c) for r in range(len(legs) + 1) for c in itertools.combinations(legs, r)]
    phases = [[c] for c in subsets] + [subsets[1:]] + [[subsets[-1], []]]
    return {"states": m.state_names, "params": m.param_names, "controls": m.control_names,
            "legs": [(l.name, bool(l.massless), str(l.length), str(l.angle), str(l.thrust))
                     for l in m.legs],
            "roles": [m.role(r) for r in ROLES], "swap": _or_error(m.leg_swap),
            "symmetry": _or_error(_symmetry, m),
            "held": [m.held_in_flight()] + [m.held_in_flight(c) for c in subsets],
            "contact_rows": [m.contact_rows(l) for l in m.legs],
            "thrust_legs": m.thrust_legs,
            "swings_through": [m.swings_through_ground(n) for n in legs],
            "reset_deficiency": [_or_error(m.reset_deficiency, c, s)
                                 for c in phases for s in (None, "swap", "tied")],
            "conservative": m.conservative, "why": m.nonconservative_reasons(),
            "gaits": json.loads(json.dumps(m.gaits)),
            "forward": m.q.index(m.forward) if m.forward is not None else None,
            "vertical": m.q.index(m.vertical) if m.vertical is not None else None,
            "scales": m.scales(p), "rest": m.rest_values(p), "hash": m.hash,
            "vector": m.param_vector({m.param_names[0]: 1.25 * m.params[0].default + 0.1}),
            "dampers": [d.name for d in m.dampers], "torques": [t.name for t in m.torques]}


def _bodies(m, p):
    """(body, what, value) of every mass and inertia at p, from the template (sympy)."""
    import sympy as sp

    vals = {sp.Symbol(n, real=True): v for n, v in zip(m.param_names, p)}
    return [(b.name, what, float(sp.sympify(getattr(b, what)).subs(vals)))
            for b in [*m.point_masses, *m.rigid_bodies]
            for what in ("mass", "inertia") if getattr(b, what, None) is not None]


@pytest.mark.parametrize("name", MODEL_NAMES + [str(TEST_MODELS / f) for f in
                                                 ("quad7.py", "vertical_pair.py")])
def test_description_answers_as_the_template(name):
    """The description, through its JSON text, gives the template's answers (at the defaults
    and at other parameter values: scales, rest values and body masses are evaluated, not
    stored), for every shipped model and a test model."""
    m = load_model(name)
    mi = ModelInfo(json.loads(json.dumps(describe(m))))
    rng = np.random.default_rng(1)
    for p in (m.param_vector(), [v * rng.uniform(0.8, 1.2) for v in m.param_vector()]):
        assert _answers(mi, p) == _answers(m, p)
        got = [(b, w, v) for b, w, _, v in mi.body_values(p)]
        assert [(b, w) for b, w, _ in got] == [(b, w) for b, w, _ in _bodies(m, p)]
        assert [v for *_, v in got] == pytest.approx([v for *_, v in _bodies(m, p)],
                                                     rel=1e-14)
    import sympy as sp
    p = [v * 1.1 + 0.01 for v in m.param_vector()]
    vals = {sp.Symbol(n, real=True): v for n, v in zip(m.param_names, p)}
    mass = sum(pm.mass for pm in m.point_masses) + sum(b.mass for b in m.rigid_bodies)
    assert mi.scales(p)["mass"] == pytest.approx(float(sp.sympify(mass).subs(vals)), rel=1e-14)
    assert mi.scales(p)["gravity"] == pytest.approx(float(m.gravity.subs(vals)), rel=1e-14)


def _python(code: str) -> subprocess.CompletedProcess:
    """`python -c code` in a fresh process (from the tests directory), which must succeed."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, cwd=Path(__file__).parent)
    assert r.returncode == 0, r.stderr
    return r


def test_warm_solve_imports_no_sympy_and_equals_the_cold_one(compiled):
    """A solve on a cached model reads the description: sympy is never imported, model.py is
    never loaded, and the result equals the one from the executed template."""
    cm = compiled("nc_hopper")
    from slipgen import jobs
    jobs.solve(cm, "HP", {"y": 1.5})      # the phase flows and steps built (they need sympy)
    assert isinstance(cached_description(cm.model.source_path), ModelInfo)
    code = ("import sys, json; from slipgen.cli import cli\n"
            "try:\n cli(['solve', 'nc_hopper', '--gait', 'HP', '--fix', 'y=1.5', '--json'])\n"
            "except SystemExit as e:\n assert not e.code, e.code\n"
            "print(json.dumps(['sympy' in sys.modules, 'slipgen.model' in sys.modules]),"
            " file=sys.stderr)")
    r = _python(code)
    assert json.loads(r.stderr.strip().splitlines()[-1]) == [False, False]
    warm = json.loads(r.stdout)
    cold_code = ("import json; from slipgen import jobs; from slipgen.model import load_model\n"
                 "from slipgen.codegen import CompiledModel\n"
                 "o = jobs.solve(CompiledModel(load_model('nc_hopper')), 'HP', {'y': 1.5})\n"
                 "print(json.dumps({'apex': o.apex, 'multipliers': o.multipliers,"
                 " 'sympy': 'sympy' in __import__('sys').modules}))")
    cold = json.loads(_python(cold_code).stdout)
    assert cold["sympy"]                                   # the template was executed
    assert warm["apex"] == cold["apex"] and warm["multipliers"] == cold["multipliers"]


def _model_dir(tmp_path, helper_value="80.0"):
    d = tmp_path / "models"
    d.mkdir(exist_ok=True)
    (d / "mass_helper.py").write_text(f"MASS = {helper_value}\n")
    src = Path(load_model("slip").source_path).read_text()
    src = src.replace('Template("slip"', 'Template("myslip"')
    src = src.replace('model.parameter("m", 80.0,', 'model.parameter("m", MASS,')
    src = src.replace("from slipgen.model import SwingFixed, Template",
                      "from mass_helper import MASS\nfrom slipgen.model import SwingFixed, Template")
    assert "import MASS" in src
    (d / "myslip.py").write_text(src)
    return d / "myslip.py"


def test_edits_outside_the_compiled_code_rebuild_nothing(tmp_path, monkeypatch):
    """Editing a seed, or a helper module the model imports, re-executes the model file once
    (the description is renewed) and compiles nothing; the next command is warm again."""
    monkeypatch.setenv("SLIPGEN_CACHE_DIR", str(tmp_path / "cache"))
    f = _model_dir(tmp_path)
    m = open_model(str(f))
    assert isinstance(m, Model)                        # first time: executed and described
    assert [Path(k).name for k in m.dependencies] == ["mass_helper.py"]
    assert CompiledModel(m).built
    warm = open_model(str(f))
    assert isinstance(warm, ModelInfo) and warm.param("m").default == 80.0
    assert not CompiledModel(warm).built
    # a seed edited: the new seed is seen, nothing is compiled
    f.write_text(f.read_text() + '\nmodel.gait("run2", "hop", seed={"apex": {"y": 0.95}})\n')
    m2 = open_model(str(f))
    assert isinstance(m2, Model) and "run2" in m2.gaits
    assert not CompiledModel(m2).built
    assert "run2" in open_model(str(f)).gaits and isinstance(open_model(str(f)), ModelInfo)
    # the imported helper edited: the description is stale, the new value is seen
    (f.parent / "mass_helper.py").write_text("MASS = 70.0\n")
    m3 = open_model(str(f))
    assert isinstance(m3, Model) and m3.param("m").default == 70.0
    assert not CompiledModel(m3).built                 # a parameter's value is not compiled
    assert open_model(str(f)).param("m").default == 70.0


def test_a_changed_declaration_rebuilds(tmp_path, monkeypatch):
    monkeypatch.setenv("SLIPGEN_CACHE_DIR", str(tmp_path / "cache"))
    f = _model_dir(tmp_path)
    assert CompiledModel(open_model(str(f))).built
    f.write_text(f.read_text() + '\nmodel.damper("leg_damper", 0.1 * m, l)\n')
    cm = CompiledModel(open_model(str(f)))
    assert cm.built and [d.name for d in cm.model.dampers] == ["leg_damper"]


def test_a_corrupt_description_falls_back_to_the_model_file(tmp_path, monkeypatch):
    monkeypatch.setenv("SLIPGEN_CACHE_DIR", str(tmp_path / "cache"))
    f = _model_dir(tmp_path)
    open_model(str(f))
    (desc,) = (tmp_path / "cache" / "models").glob("myslip_*.json")
    for text in ("", "[1, 2]", '{"slipgen": 1}', desc.read_text()[:40]):
        desc.write_text(text)
        assert isinstance(open_model(str(f)), Model)
        assert isinstance(open_model(str(f)), ModelInfo)    # rewritten
        os.utime(desc)
