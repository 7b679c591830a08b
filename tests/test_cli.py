"""The command line: contract, --json, one-line errors with non-zero exit."""
import json
import subprocess
import sys

import pytest

from slipgen.cli import main


def run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_models_lists_all_templates(capsys):
    code, out, _ = run(["models", "--json"], capsys)
    rows = json.loads(out)
    assert code == 0
    assert {r["name"] for r in rows} >= {"slip", "extended_slip_hopper", "extended_slip_biped",
                                         "nc_hopper", "nc_biped", "pantograph"}
    nc = next(r for r in rows if r["name"] == "nc_hopper")
    assert nc["parameters"] == ["m_b", "m_f", "k_l", "k_alpha", "b_l", "b_alpha", "l_0",
                                "alpha_0", "g", "l_thrust"]
    assert nc["controls"] == ["l_thrust"] and nc["dof"] == 4


@pytest.mark.parametrize("args,needle", [
    (["show", "nc_hoper"], "known models: extended_slip_biped"),
    (["simulate", "nc_hopper", "--set", "k_q=3", "--apex", "y=1.2"], "unknown parameter 'k_q'"),
    (["simulate", "nc_hopper", "--apex", "y=0.5"], "not above the ground"),
    (["simulate", "nc_hopper", "--apex", "zz=1"], "unknown state 'zz'"),
    (["simulate", "nc_hopper", "--set", "m_b=-1", "--apex", "y=1.2"], "below its lower bound"),
    (["simulate", "nc_hopper", "--apex", "y=abc"], "not a number"),
    (["solve", "nc_hopper", "--gait", "G9"], "unknown gait 'G9'"),
    (["floquet", "/nonexistent/orbit.json"], "no such file"),
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=1.3", "--fix",
      "y=1.3"], "--fix y: y is the quantity continued"),      # had been a LinAlgError traceback
    (["continue", "nc_hopper", "--gait", "HP", "--from", "y=1.2", "--to", "y=1.3",
      "--ds-near", "-1"], "--ds-near: must be >= 0"),
])
def test_bad_input_gives_one_line_error(args, needle, capsys):
    code, out, err = run(args, capsys)
    assert code == 2
    assert out == ""
    assert needle in err and err.count("\n") == 1


def test_model_file_with_error_names_file_and_problem(tmp_path, capsys):
    f = tmp_path / "broken.py"
    f.write_text("from slipgen.model import Template\nmodel = Template('broken', 'x')\n"
                 "x, y = model.coordinates('x y')\nmodel.point_mass('b', 1, (x, y + zz))\n")
    code, out, err = run(["show", str(f)], capsys)
    assert code == 2 and str(f) in err and "NameError" in err and ":4:" in err
    f.write_text("from slipgen.model import Template\nmodel = Template('broken', 'x')\n"
                 "x, y = model.coordinates('x y')\n")
    code, out, err = run(["show", str(f)], capsys)
    assert code == 2 and "no gravity" in err


def test_solve_then_floquet_json_roundtrip(tmp_path, capsys):
    out_file = tmp_path / "o.json"
    code, out, _ = run(["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.5",
                        "--out", str(out_file), "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    for key in ("model", "model_hash", "gait", "params", "controls", "apex", "events", "period",
                "residual", "multipliers", "stable", "energy", "stats"):
        assert key in d
    assert set(d["apex"]) == {"x", "y", "alpha", "l", "dx", "dy", "dalpha", "dl"}
    assert [e["name"] for e in d["events"]] == ["TD", "Thrust", "LO", "Apex"]
    assert json.loads(out_file.read_text())["apex"] == d["apex"]
    code, out, _ = run(["floquet", str(out_file), "--method", "fd", "--json"], capsys)
    f = json.loads(out)
    assert code == 0 and f["method"] == "fd" and len(f["monodromy"]) == 6
    mu_ex = sorted(abs(complex(*m)) for m in d["multipliers"])
    mu_fd = sorted(abs(complex(*m)) for m in f["multipliers"])
    assert max(abs(a - b) for a, b in zip(mu_ex, mu_fd)) < 1e-5


def test_a_solve_without_fix_holds_the_seeds_or_the_apex_value(tmp_path, capsys):
    """Without --fix a seed orbit's own fix holds (found at y = 1.3, solved at 1.3, not at the
    gait's declared 1.5), --apex y=1.3 holds y = 1.3, the text says what was held, and a seed
    of another gait is named in a warning."""
    seed = tmp_path / "s.json"
    code, _, _ = run(["solve", "nc_hopper", "--gait", "HP", "--fix", "y=1.3", "--out",
                      str(seed)], capsys)
    assert code == 0
    code, out, _ = run(["solve", "nc_hopper", "--gait", "HP", "--seed", str(seed), "--json"],
                       capsys)
    assert code == 0 and json.loads(out)["apex"]["y"] == pytest.approx(1.3, abs=1e-12)
    code, out, _ = run(["solve", "nc_hopper", "--gait", "HP", "--apex", "y=1.3"], capsys)
    assert code == 0 and "held (no --fix given): y=1.3\n" in out and "y=1.3 " in out
    g2 = tmp_path / "g2.json"
    assert run(["solve", "nc_hopper", "--gait", "G2", "--fix", "dx=2", "--out", str(g2)],
               capsys)[0] == 0
    code, out, err = run(["solve", "nc_hopper", "--gait", "HP", "--seed", str(g2)], capsys)
    assert code == 0 and "held (no --fix given): dx=2" in out
    assert "warning: the seed is an orbit of gait G2, solved here as HP" in err


def test_simulate_json_plot_and_animation(tmp_path, capsys):
    png, gif = tmp_path / "s.png", tmp_path / "s.gif"
    code, out, _ = run(["simulate", "nc_hopper", "--apex", "y=1.3", "--control",
                        "l_thrust=0.1", "--strides", "2", "--json", "--plot", str(png),
                        "--animate", str(gif)], capsys)
    d = json.loads(out)
    assert code == 0 and len(d["strides"]) == 2
    s = d["strides"][0]
    assert [e["name"] for e in s["events"]] == ["TD", "Thrust", "LO", "Apex"]
    assert abs(s["apex_end"]["dy"]) < 1e-10
    assert s["energy"]["end"] < s["energy"]["start"]        # thrust 0.1 does not sustain y=1.3
    assert png.stat().st_size > 10000 and gif.read_bytes()[:3] == b"GIF"


def test_console_script_exit_code():
    r = subprocess.run([sys.executable, "-m", "slipgen.cli", "solve", "nc_hopper", "--gait",
                        "HP", "--fix", "y=1.5,dx=0"], capture_output=True, text=True)
    # the wrong number of fixes is bad input (2), not a failed computation (1)
    assert r.returncode == 2 and "needs exactly 1 --fix" in r.stderr and r.stdout == ""


def test_simulate_names_the_half_strides_of_a_swap_pattern(capsys):
    """A half-stride ('swap') pattern is simulated as a half stride and its mirror image per
    stride: --strides 1 prints two records, named as the two halves of stride 1."""
    code, out, _ = run(["simulate", "extended_slip_biped", "--apex", "y=1.3", "--strides", "1"],
                       capsys)
    assert code == 0
    assert "stride 1, first half: TD_R@" in out and "stride 1, second half: TD_L@" in out
    assert "stride 2" not in out
