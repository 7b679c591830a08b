"""Model authors (issue 17): roles, any leg names and declared symmetries, structural trivial
multipliers, seeds without guessing, joint torques and per-leg controls, and the README's
worked examples (each written to a directory outside models/ and run)."""
import json
import re
from pathlib import Path

import numpy as np
import pytest

from slipgen.cli import main
from slipgen.codegen import compile_model
from slipgen.errors import ModelError, SolveError
from slipgen.floquet import classify
from slipgen.hybrid import pattern_for
from slipgen.model import load_model, load_model_file
from slipgen.orbit import orbit_solver, solve_gait

README = Path(__file__).resolve().parent.parent / "README.md"


def example(name: str) -> str:
    m = re.search(rf"<!-- author-example {name} -->\s*```python\n(.*?)```\s*"
                  r"<!-- /author-example -->", README.read_text(), re.S)
    assert m, f"README lost its author example {name}"
    return m.group(1)


@pytest.fixture
def guide(tmp_path, monkeypatch):
    d = tmp_path / "my_models"
    d.mkdir()
    for name in ("vertical_hopper", "mirror_biped", "placed_hopper"):
        (d / f"{name}.py").write_text(example(name))
    monkeypatch.setenv("SLIPGEN_MODELS_PATH", str(d))
    return d


def write_model(tmp_path, name, source):
    f = tmp_path / f"{name}.py"
    f.write_text(source)
    return f


# -- 1. roles ------------------------------------------------------------------------------

def test_vertical_hopper_without_horizontal_coordinate_matches_nc_hopper(guide, compiled,
                                                                         capsys):
    """Trap 1: no dummy x is needed, and the coordinates' order does not matter. The vertical
    hopper is nc_hopper hopping in place without the swing: same thrust, same vertical
    multiplier; its foot cannot move sideways, so 2 trivial zeros, not 3."""
    m = load_model("vertical_hopper")
    assert m.role("vertical") == "h" and m.role("forward") is None
    cm = compile_model(m)
    o = solve_gait(cm, "HP", {"h": 1.5}, apex={"h": 1.5})
    ref = solve_gait(compiled("nc_hopper"), "HP", {"y": 1.5})
    assert abs(o.controls["l_thrust"] - ref.controls["l_thrust"]) < 1e-8
    assert orbit_solver(cm, "HP").resimulate(o) < 1e-9
    assert main(["solve", "vertical_hopper", "--gait", "HP", "--apex", "h=1.5"]) == 0
    out = capsys.readouterr().out
    assert "multipliers: 0.4614, ~0 (trivial: reset) x2" in out


HOPPER = '''
from slipgen.model import SwingFixed, Template
model = Template("NAME", "test")
COORDS
m = model.parameter("m", 1.0, "m", "mass")
g = model.parameter("g", 1.0, "g", "gravity")
model.set_gravity(g)
model.point_mass("body", m, BODY)
model.massless_leg("leg", hip=BODY, angle=a, length=l, flight_length=1,
                   swing=SwingFixed(0.3))
model.spring("s", 20, l, rest=1)
ROLES
'''


def hopper(tmp_path, name, coords, body, roles=""):
    src = HOPPER.replace("NAME", name).replace("COORDS", coords).replace("BODY", body) \
        .replace("ROLES", roles)
    return write_model(tmp_path, name, src)


def test_roles_are_checked_and_missing_roles_refused(tmp_path):
    # the first two coordinates are no longer (x, y): names y, x or declared roles decide
    m = load_model_file(hopper(tmp_path, "h1", 'q1, q2, a, l = model.coordinates("q1 q2 a l")',
                               "(q1, q2)", "model.roles(vertical=q2, horizontal=q1)"))
    assert (m.role("vertical"), m.role("forward_rate")) == ("q2", "dq1")
    m = load_model_file(hopper(tmp_path, "h2", 'y, x, a, l = model.coordinates("y x a l")',
                               "(x, y)"))
    assert (m.role("vertical"), m.role("forward")) == ("y", "x")
    with pytest.raises(ModelError, match="no vertical coordinate"):
        load_model_file(hopper(tmp_path, "h3", 'q1, q2, a, l = model.coordinates("q1 q2 a l")',
                               "(q1, q2)"))
    with pytest.raises(ModelError, match="does not translate the mass body"):
        load_model_file(hopper(tmp_path, "h4", 'x, y, a, l = model.coordinates("x y a l")',
                               "(x, y)", "model.roles(vertical=a, horizontal=x)"))
    with pytest.raises(ModelError, match="vertical coordinate x does not translate"):
        load_model_file(hopper(tmp_path, "h5", 'x, y, a, l = model.coordinates("x y a l")',
                               "(x, y)", "model.roles(vertical=x, horizontal=y)"))


# -- 2. legs of any names, declared symmetries --------------------------------------------------

def test_patterns_and_symmetry_for_legs_F_and_H():
    m = load_model("quad_bound")
    assert pattern_for(m, "hop").spec == "events:TD_FH LO_FH Apex tied"
    assert pattern_for(m, "single_stance").spec == "events:TD_F LO_F Apex swap"
    from slipgen.simulate import mirrored

    assert mirrored(pattern_for(m, "single_stance")).spec == "events:TD_H LO_H Apex swap"
    S = m.leg_symmetry()
    x = np.arange(1.0, m.nx + 1)
    Sx = dict(zip(m.state_names, S.apply(x)))
    v = dict(zip(m.state_names, x))
    assert Sx["phi"] == -v["phi"] and Sx["x"] == -v["x"] and Sx["y"] == v["y"]
    assert Sx["alpha_F"] == -v["alpha_H"] and Sx["l_H"] == v["l_F"] and Sx["dphi"] == -v["dphi"]
    assert np.allclose(S.apply(S.apply(x)), x)


def test_a_map_that_is_not_a_symmetry_is_refused(tmp_path):
    src = (Path(__file__).resolve().parent.parent / "models" / "quad_bound.py").read_text()
    bad = src.replace("states={x: -x, phi: -phi", "states={phi: -phi").replace(
        '"quad_bound"', '"quad_bad"')
    m = load_model_file(write_model(tmp_path, "quad_bad", bad))
    with pytest.raises(ModelError, match="kinetic energy"):
        m.leg_symmetry()
    with pytest.raises(ModelError, match="symmetry mirror does not leave"):
        pattern_for(m, "single_stance")
    # legs with other names and no declared symmetry: 'swap' is refused, not ignored
    a = src.index("model.symmetry(")
    src2 = (src[:a] + src[src.index("\n\n", a):]).replace('"quad_bound"', '"quad_nosym"')
    m2 = load_model_file(write_model(tmp_path, "quad_nosym", src2))
    with pytest.raises(ModelError, match="need a symmetry"):
        pattern_for(m2, "single_stance")


def test_mirror_biped_gaits_have_the_multipliers_of_the_RL_biped(guide, compiled):
    """The README's F/H example: the mirror and the R<->L exchange differ by the reflection,
    so the full-stride multipliers of RP agree and the symmetric/antisymmetric blocks of HP
    are exchanged."""
    from slipgen.floquet import floquet

    cm = compile_model(load_model("mirror_biped"))
    ref = compiled("extended_slip_biped")
    for gait in ("RP", "HP"):
        o = solve_gait(cm, gait)
        r = solve_gait(ref, gait)
        fo = floquet(orbit_solver(cm, gait), o)
        fr = floquet(orbit_solver(ref, gait), r)
        assert orbit_solver(cm, gait).resimulate(o) < 1e-10
        if gait == "RP":
            a = sorted(abs(z) for z in fo.full_stride)
            b = sorted(abs(z) for z in fr.full_stride)
            assert np.allclose(a, b, atol=1e-7)
            assert fo.multipliers[0].real == pytest.approx(-fr.multipliers[0].real, rel=1e-7)
        else:
            assert abs(fo.multipliers[0]) == pytest.approx(abs(fr.multipliers[0]), rel=1e-7)
            assert abs(fo.multipliers[0]) == pytest.approx(1.70796, abs=1e-5)
            assert (fo.symmetry[0], fr.symmetry[0]) == ("antisymmetric", "symmetric")


def test_quad_bound_pronking_tied_by_the_mirror(compiled):
    cm = compiled("quad_bound")
    o = solve_gait(cm, "PR")
    a = o.apex
    assert a["phi"] == 0 and a["dx"] == 0 and a["alpha_H"] == -a["alpha_F"]
    from slipgen.floquet import floquet

    fl = floquet(orbit_solver(cm, "PR"), o)
    anti = [abs(z) for z, t, l in zip(fl.multipliers, fl.symmetry, fl.labels)
            if t == "antisymmetric" and not l]
    assert max(anti) > 1            # pronking in place is unstable to pitching (bounding)
    assert fl.labels.count("trivial: energy") == 1
    resets = [t for t, l in zip(fl.symmetry, fl.labels) if l == "trivial: reset"]
    assert sorted(resets) == ["antisymmetric", "symmetric"]    # one per leg, F and H


BD_APEX = {"y": 1.2, "alpha_F": 0.213075, "alpha_H": -0.0169986, "dx": 0.109583,
           "dphi": -0.683791, "dalpha_F": 0.114262, "dalpha_H": 0.471044}


def test_quad_bound_bounding_from_an_apex_state(compiled):
    cm = compiled("quad_bound")
    o = solve_gait(cm, "BD", {"y": 1.2}, apex=BD_APEX)
    assert orbit_solver(cm, "BD").resimulate(o) < 1e-9
    assert abs(o.apex["dphi"] + 0.683791) < 1e-5 and o.apex["dx"] > 0.1
    assert [e["name"] for e in o.events] == ["TD_F", "LO_F", "TD_H", "LO_H", "Apex"]


@pytest.mark.slow
def test_seed_search_finds_quad_bound_bounding(compiled):
    from slipgen.seeds import seed_search

    found, stats = seed_search(compiled("quad_bound"), "BD", {"y": 1.2}, samples=128)
    assert found
    o = found[0].orbit
    assert orbit_solver(compiled("quad_bound"), "BD").resimulate(o) < 1e-9


# -- 3. trivial multipliers from structure ---------------------------------------------------

def test_classify_counts_trivial_zeros_never_by_size():
    m = load_model("nc_hopper")
    M = np.diag([2.0, 0.5, 1e-10, 1e-14, 0.0, 0.0])
    mu, labels, stable = classify(m, M, zeros=2)
    assert labels.count("trivial: reset") == 2
    assert labels[mu.tolist().index(1e-10)] == "" and labels[mu.tolist().index(1e-14)] == ""
    assert not stable


def test_trunk_slip_hp_has_no_false_special_points(compiled):
    """Trap 3 (regression): along trunk_slip's HP no non-trivial multiplier crosses +1 or -1
    (one is > 7, the rest inside the unit circle, one as small as 1e-14 with a stiff hip
    damper), so no special point; the count of trivial multipliers stays 3."""
    from slipgen.continuation import continue_gait

    cm = compiled("trunk_slip")
    for b_h in (0.1, 3.0):
        br = continue_gait(cm, "HP", "y", 1.2, 3.0, {}, {"b_h": b_h}, max_points=60)[0]
        assert not br.special_points
        assert br.points[-1].apex["y"] == pytest.approx(3.0)
        for o in br.points:
            assert o.multiplier_labels.count("trivial: reset") == 3
            nt = [abs(complex(*z)) for z, l in zip(o.multipliers, o.multiplier_labels) if not l]
            assert nt[0] > 7 and max(nt[1:]) < 0.9
        if b_h == 3.0:
            assert min(min(abs(complex(*z)) for z, l in zip(o.multipliers, o.multiplier_labels)
                           if not l) for o in br.points) < 1e-8


def test_conservativeness_is_derived(tmp_path, capsys):
    lossy = (Path(__file__).resolve().parent.parent / "models" / "nc_hopper.py").read_text()
    for cut in ('model.damper("leg_damper", b_l, l)\n', 'model.damper("hip_damper", b_alpha, alpha)\n'):
        lossy = lossy.replace(cut, "")
    lossy = lossy.replace(' + leg.thrust * l_thrust', '').replace(
        'l_thrust = model.control("l_thrust", 0.1, "l_0", "rest-length increase from thrust to '
        'liftoff")', '').replace('"nc_hopper"', '"lossy_hopper"')
    lossy = lossy[:lossy.index("model.gait(")]
    f = write_model(tmp_path, "lossy_hopper", lossy)
    m = load_model_file(f)
    assert not m.dampers and not m.control_names
    assert not m.conservative
    assert m.nonconservative_reasons() == ["touchdown losses of the foot mass of leg(s) leg"]
    assert load_model("slip").conservative and load_model("quad_bound").conservative
    orbit = solve_gait(compile_model(load_model("nc_hopper")), "HP").to_dict()
    orbit["model"] = "lossy_hopper"
    (tmp_path / "passive.json").write_text(json.dumps(orbit))
    import os

    os.environ["SLIPGEN_MODELS_PATH"] = str(tmp_path)
    try:
        rc = main(["solve", "nc_hopper", "--gait", "HP", "--from-passive",
                   str(tmp_path / "passive.json")])
    finally:
        del os.environ["SLIPGEN_MODELS_PATH"]
    err = capsys.readouterr().err
    assert rc == 2 and "not conservative" in err and "touchdown losses" in err


def test_solve_failing_resimulation_writes_nothing(compiled, tmp_path, monkeypatch, capsys):
    from slipgen.orbit import OrbitSolver

    compiled("nc_hopper")
    monkeypatch.setattr(OrbitSolver, "resimulate", lambda self, orbit, tol=1e-12: 1.4)
    out = tmp_path / "o.json"
    rc = main(["solve", "nc_hopper", "--gait", "HP", "--out", str(out)])
    assert rc == 1 and not out.exists()
    assert "does not re-simulate periodic" in capsys.readouterr().err


# -- 4. seeds --------------------------------------------------------------------------------

def test_solve_from_apex_simulate_json_and_minimal_orbit(compiled, tmp_path, capsys):
    compiled("nc_hopper")
    ref = solve_gait(compiled("nc_hopper"), "HP", {"y": 1.5})
    assert main(["solve", "nc_hopper", "--gait", "HP", "--apex", "y=1.5", "--control",
                 "l_thrust=0.15", "--json"]) == 0
    o = json.loads(capsys.readouterr().out)
    assert abs(o["controls"]["l_thrust"] - ref.controls["l_thrust"]) < 1e-9
    sim = tmp_path / "sim.json"
    assert main(["simulate", "nc_hopper", "--apex", "y=1.5", "--control", "l_thrust=0.2",
                 "--json"]) == 0
    sim.write_text(capsys.readouterr().out)
    hand = tmp_path / "hand.json"
    hand.write_text(json.dumps({"apex": {"y": 1.5}, "controls": {"l_thrust": 0.2}}))
    for f in (sim, hand):
        assert main(["solve", "nc_hopper", "--gait", "HP", "--seed", str(f), "--json"]) == 0
        o = json.loads(capsys.readouterr().out)
        assert abs(o["controls"]["l_thrust"] - ref.controls["l_thrust"]) < 1e-9
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"model": "nc_hopper"}))
    assert main(["solve", "nc_hopper", "--gait", "HP", "--seed", str(bad)]) == 2
    assert "neither shooting unknowns" in capsys.readouterr().err


def test_seed_command_finds_nc_hopper_hp_from_no_seed(compiled, tmp_path, capsys):
    compiled("nc_hopper")
    ref = solve_gait(compiled("nc_hopper"), "HP", {"y": 1.5})
    assert main(["seed", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--samples", "8",
                 "--out", str(tmp_path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert len(d["orbits"]) == 1
    o = d["orbits"][0]
    assert o["resimulation_residual"] < 1e-9
    assert abs(o["controls"]["l_thrust"] - ref.controls["l_thrust"]) < 1e-9
    assert Path(o["file"]).exists()
    assert main(["seed", "nc_hopper", "--gait", "HP", "--fix", "y=1.5", "--range",
                 "q=0:1"]) == 2


# -- 5. actuation and per-leg controls --------------------------------------------------------

def test_actuated_hip_places_the_leg_for_forward_hopping(guide):
    from slipgen.seeds import seed_search

    cm = compile_model(load_model("placed_hopper"))
    found, _ = seed_search(cm, "H", {"y": 1.3, "dx": 0.5}, samples=4)
    o = found[0].orbit
    assert orbit_solver(cm, "H").resimulate(o) < 1e-8
    assert abs(o.controls["alpha_c"]) > 0.1 and o.apex["dx"] == 0.5
    from slipgen.continuation import continue_gait

    br = continue_gait(cm, "H", "y", 1.3, 1.5, {"dx": 0.5}, {}, seed=o, max_points=30)[0]
    assert br.points[-1].apex["y"] == pytest.approx(1.5)
    assert all(pt.apex["dx"] == pytest.approx(0.5) for pt in br.points)
    assert len({round(pt.controls["alpha_c"], 6) for pt in br.points}) > 2
    # in place the servo target is 0 and the orbit is the symmetric hop
    o0 = solve_gait(cm, "H", {"y": 1.3, "dx": 0.0}, apex={"y": 1.3})
    assert abs(o0.controls["alpha_c"]) < 1e-9


TORQUE = '''
"""Trunk hopper with a hip torque tau (a control) and per-leg thrusts."""
SOURCE
'''


def test_joint_torque_as_a_control(tmp_path, monkeypatch):
    """A control-valued hip torque between trunk and leg enters the equations (Q = tau
    d(alpha - phi)/dq), is an unknown or fixed in shooting, and the energy ledger with its
    work closes."""
    from slipgen.energetics import orbit_energetics
    from slipgen.mechanics import Mechanics

    src = (Path(__file__).resolve().parent.parent / "models" / "trunk_slip.py").read_text()
    src = src.replace('"trunk_slip"', '"torque_slip"') + (
        'tau = model.control("tau", 0.0, "m_tot g l_0", "hip torque")\n'
        'model.torque("hip_motor", tau, alpha - phi)\n'
        'model.gait("H", "hop")\n')
    f = write_model(tmp_path, "torque_slip", src)
    monkeypatch.setenv("SLIPGEN_MODELS_PATH", str(tmp_path))
    m = load_model("torque_slip")
    me = Mechanics(m)
    tau_s = [s for s in me.p if str(s) == "tau"][0]
    assert list(me.actuation) == [0, 0, -tau_s, tau_s, 0]
    cm = compile_model(m)
    o = solve_gait(cm, "H", {"y": 1.5, "tau": 0.0}, apex={"y": 1.5})
    ref = solve_gait(cm, "H", {"y": 1.5, "dx": 0.0}, apex={"y": 1.5})
    assert abs(ref.controls["tau"]) < 1e-9               # tau as an unknown
    assert abs(o.controls["l_thrust"] - 0.18387569) < 1e-7
    o2 = solve_gait(cm, "H", {"y": 1.5, "tau": 0.002}, apex={"y": 1.5})
    e = orbit_energetics(cm, orbit_solver(cm, "H").pattern, o2)
    assert abs(e["balance_residual"]) < 1e-8
    # a constant torque on an angle that returns does no work over a stride ...
    assert abs(e["torque_work"]["hip_motor"]) < 1e-9
    # ... but it changes the orbit: the hop tilts
    assert max(abs(o2.apex[k] - o.apex[k]) for k in o.apex) > 1e-4


PER_LEG = '''
"""Biped with massless legs and a thrust control per leg."""
from slipgen.model import SwingSpring, Template
model = Template("per_leg", "per-leg thrust")
x, y, a_R, l_R, a_L, l_L = model.coordinates("x y a_R l_R a_L l_L")
m = model.parameter("m", 1.0, "m", "mass")
g = model.parameter("g", 1.0, "g", "gravity")
b = model.parameter("b", 1.0, "m sqrt(g/l_0)", "leg damping")
model.set_gravity(g)
model.point_mass("body", m, (x, y))
for side, a, l in (("R", a_R, l_R), ("L", a_L, l_L)):
    u = model.control("l_thrust_" + side, 0.1, "l_0", "thrust of leg " + side)
    leg = model.massless_leg(side, hip=(x, y), angle=a, length=l, flight_length=1,
                             swing=SwingSpring(5, 0))
    model.spring("spring_" + side, 20, l, rest=1 + leg.thrust * u)
    model.damper("damper_" + side, b, l)
model.gait("HP", "events:TD_RL Thrust_RL LO_RL Apex", seed={"apex": {"y": 1.2}})
'''


def test_per_leg_controls_alongside(tmp_path, monkeypatch):
    write_model(tmp_path, "per_leg", PER_LEG)
    monkeypatch.setenv("SLIPGEN_MODELS_PATH", str(tmp_path))
    m = load_model("per_leg")
    assert m.control_names == ["l_thrust_R", "l_thrust_L"] and m.thrust_legs == ["R", "L"]
    cm = compile_model(m)
    o = solve_gait(cm, "HP", {"y": 1.2, "l_thrust_R": 0.05})
    assert orbit_solver(cm, "HP").resimulate(o) < 1e-9
    u_L = o.controls["l_thrust_L"]
    assert abs(u_L - 0.05) > 1e-3            # a family in both thrusts: one is fixed, one solved
    # the legs are alike: fixing L's thrust instead gives R the thrust L had
    o2 = solve_gait(cm, "HP", {"y": 1.2, "l_thrust_L": 0.05})
    assert abs(o2.controls["l_thrust_R"] - u_L) < 1e-5       # (an ill-conditioned family)


def test_show_simplifies_trigonometry_and_wraps(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["show", "nc_hopper", "--json"]) == 0
    T = json.loads(capsys.readouterr().out)["terms"]["T"]
    assert "sin(alpha)**2" not in T and "dalpha**2*l**2*m_f/2" in T
    assert main(["show", "nc_hopper"]) == 0
    assert max(len(line) for line in capsys.readouterr().out.splitlines()) <= 80


# -- author mistakes caught when the file is loaded ---------------------------------------------

NC = (Path(__file__).resolve().parent.parent / "models" / "nc_hopper.py").read_text()
EXT = (Path(__file__).resolve().parent.parent / "models" / "extended_slip_hopper.py").read_text()


@pytest.mark.parametrize("change,needle", [
    # a parameter named like the leg's thrust switch would be replaced by the 0/1 switch
    (('model.parameter("k_alpha"', 'model.parameter("thrust_leg"'),
     "name 'thrust_leg' is reserved: it is leg leg's thrust switch"),
    # two elements of one name: the ledger would report one of them
    (('model.spring("hip_spring"', 'model.spring("leg_spring"'),
     "spring 'leg_spring' declared twice"),
    (('model.gait("G2"', 'model.gait("HP"'), "gait 'HP' declared twice"),
    (('"hop", summary="hopping in place"', '"hopp", summary="hopping in place"'),
     "unknown pattern 'hopp'"),
    # masses checked at their defaults, not only when --set overrides them
    (('"m_f", 0.1,', '"m_f", -0.2,'), "mass of foot is -0.2 at the parameters' defaults"),
    # a coordinate no mass depends on has no equation of motion
    (('x, y, alpha, l = model.coordinates("x y alpha l")',
      'x, y, alpha, l, z = model.coordinates("x y alpha l z")'),
     "coordinate(s) z move no mass"),
])
def test_author_mistakes_are_refused_when_the_model_loads(tmp_path, change, needle):
    old, new = change
    assert old in NC, old
    with pytest.raises(ModelError, match=re.escape(needle)):
        load_model_file(write_model(tmp_path, "nc_hopper", NC.replace(old, new, 1)))


def test_a_template_named_unlike_its_file_is_refused(tmp_path):
    with pytest.raises(ModelError, match=r"declares Template\('nc_hopper'\); a model file is "
                                         "named after its model"):
        load_model_file(write_model(tmp_path, "my_hopper", NC))


def test_a_spring_on_a_massless_legs_angle_makes_the_model_nonconservative(tmp_path, compiled):
    """A hip spring on a massless leg's angle: the flight sets the angle by the swing law, so
    the spring's energy changes without work (lost at liftoff, changing in flight). The model
    is not conservative: the stride's energy is not conserved, and the multipliers are the
    monodromy's own eigenvalues (no projection on an energy level that does not exist)."""
    src = EXT.replace('Template("extended_slip_hopper"', 'Template("torsion_slip"').replace(
        'model.spring("leg_spring", k, l, rest=l_0)',
        'model.spring("leg_spring", k, l, rest=l_0)\n'
        'k_h = model.parameter("k_h", 0.5, "m_tot g l_0", "hip spring")\n'
        'model.spring("hip_spring", k_h, alpha, rest=0)')
    m = load_model_file(write_model(tmp_path, "torsion_slip", src))
    assert m.flight_springs == ["hip_spring"] and not m.conservative
    assert any("hip_spring" in r for r in m.nonconservative_reasons())
    assert load_model("extended_slip_hopper").conservative     # its leg spring rests at l_0
    cm = compile_model(m)
    from slipgen.orbit import apex_state, gait_pattern
    from slipgen.simulate import Simulator

    p = cm.params()
    st = Simulator(cm, gait_pattern(m, "HP")).stride(
        apex_state(m, {"y": 1.2, "dx": 0.3, "alpha": 0.1}, p), p)
    E = st.energy
    assert abs(E["end"] - E["start"]) > 1e-3           # energy is not a first integral
    M = np.diag([0.5, 0.2, 1e-3])
    mu, labels, _ = classify(m, M, np.array([1.0, 0.0, 0.0]))
    assert "trivial: energy" not in labels and sorted(abs(mu)) == pytest.approx([1e-3, 0.2, 0.5])
