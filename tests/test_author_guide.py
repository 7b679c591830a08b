"""The README's model-author guide, worked through: its example file, outside models/."""
import re
from pathlib import Path

import numpy as np

from slipgen.cli import main
from slipgen.codegen import compile_model
from slipgen.mechanics import Mechanics
from slipgen.model import load_model
from slipgen.orbit import OrbitSolver, solve_gait

README = Path(__file__).resolve().parent.parent / "README.md"


def example_source() -> str:
    text = README.read_text()
    m = re.search(r"<!-- author-example -->\s*```python\n(.*?)```\s*<!-- /author-example -->",
                  text, re.S)
    assert m, "README lost its author example"
    return m.group(1)


def test_readme_example_model_builds_and_solves(tmp_path, capsys, monkeypatch):
    d = tmp_path / "my_models"
    d.mkdir()
    (d / "stiff_hip_hopper.py").write_text(example_source())
    monkeypatch.setenv("SLIPGEN_CACHE_DIR", str(tmp_path / "cache"))
    model = load_model("stiff_hip_hopper", [d])
    assert model.state_names == ["x", "y", "alpha", "l", "dx", "dy", "dalpha", "dl"]
    me = Mechanics(model)
    M = np.array(me.M.subs({s: 0.3 for s in me.q}).subs(
        dict(zip(me.p, model.param_vector()))), float)
    assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0
    cm = compile_model(model)
    orbit = solve_gait(cm, "HP")
    assert orbit.apex["y"] == 1.4 and orbit.controls["l_thrust"] > 0
    assert OrbitSolver(cm, "HP").resimulate(orbit) < 1e-8
    assert main(["solve", "stiff_hip_hopper", "--gait", "HP", "--models-dir", str(d)]) == 0
    assert "stiff_hip_hopper HP: converged" in capsys.readouterr().out
