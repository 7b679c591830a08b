"""Atlas: automatic discovery, classification and naming of bifurcating gait families."""
import json

import pytest

from slipgen.atlas import build_atlas, gait_name, write_atlas


def test_nc_hopper_atlas_finds_and_names_g2(compiled, tmp_path):
    cm = compiled("nc_hopper")
    entries = build_atlas(cm, "HP", (1.1, 1.6), depth=1, max_points=40, branch_points=30,
                          ds_max=0.1)
    names = [e.name for e in entries]
    assert names[0] == "HP" and "G2" in names       # thesis: nc_hopper shows G2 only
    g2 = entries[names.index("G2")]
    assert g2.parent == "HP" and g2.classification["retraction"] is True
    assert g2.classification["swing_oscillations"] == 1
    assert 1.15 < g2.bifurcation["value"] < 1.3
    info = write_atlas(entries, tmp_path / "atlas", "nc_hopper")
    assert (tmp_path / "atlas" / "atlas.png").stat().st_size > 10000
    d = json.loads((tmp_path / "atlas" / "G2.json").read_text())
    assert d["classification"]["retraction"] and d["parent"] == "HP"
    assert "| G2 | HP |" in (tmp_path / "atlas" / "summary.md").read_text()
    assert len(info["branches"]) == len(entries)


@pytest.mark.parametrize("osc,retr,foot,name", [
    (1, False, "one leg", "G1"), (1, True, "one leg", "G2"), (2, False, "one leg", "G3"),
    (3, True, "one leg", "G6"), (1, True, "alternating", "R2"), (1, False, "together", "H1"),
    (2, True, "sequential", "S4"), (1, True, "alternating, unequal halves", "R2a")])
def test_thesis_and_gan_naming(osc, retr, foot, name):
    cls = {"swing_oscillations": osc, "retraction": retr, "footfall": foot, "in_place": False}
    assert gait_name(None, "", cls) == name
    assert gait_name(None, "", {**cls, "doubled": True}) == name + "x2"


def test_in_place_naming():
    base = {"swing_oscillations": 2, "retraction": False, "in_place": True}
    assert gait_name(None, "", {**base, "footfall": "together", "opposed": True}) == "GP3"
    assert gait_name(None, "", {**base, "footfall": "together"}) == "HP"
    assert gait_name(None, "", {**base, "footfall": "alternating"}) == "RP"
    assert gait_name(None, "", {**base, "footfall": "sequential"}) == "SP3"
    assert gait_name(None, "", {**base, "footfall": "together", "flight": False}) == "W3"


def test_atlas_records_a_failing_branch_goes_on_and_resumes(compiled, tmp_path, monkeypatch):
    """One family's switch fails (injected): it is recorded with its reason in summary.json and
    summary.md, the others are written; a second run on the directory recomputes nothing."""
    import slipgen.atlas as atlas
    from slipgen.errors import SimulationError

    cm = compiled("extended_slip_biped")
    real = atlas._switch
    calls = []

    def flaky(cm_, solver, parent, sp, *a, **k):
        calls.append(sp["value"])
        if len(calls) == 2:
            raise SimulationError("injected failure")
        return real(cm_, solver, parent, sp, *a, **k)

    monkeypatch.setattr(atlas, "_switch", flaky)
    out = tmp_path / "atlas"
    failures = []
    entries = build_atlas(cm, "HP", (1.1, 1.3), depth=1, max_points=60, branch_points=15,
                          ds_max=0.05, out=out, failures=failures)
    write_atlas(entries, out, "extended_slip_biped", failures=failures)
    summary = json.loads((out / "summary.json").read_text())
    errors = [f["error"] for f in summary["failures"]]
    assert errors.count("injected failure") == 1
    assert "injected failure" in (out / "summary.md").read_text()
    assert len(entries) >= 3 and all((out / f"{e.name}.json").exists() for e in entries)
    kinds = {e.bifurcation["type"] for e in entries[1:]}
    assert {"symmetry_breaking", "period_doubling"} <= kinds
    # resume: finished branches are read back, only the failed one is tried again
    n = len(calls)
    again = build_atlas(cm, "HP", (1.1, 1.3), depth=1, max_points=60, branch_points=15,
                        ds_max=0.05, out=out, failures=[])
    assert len(calls) == n + len(errors)          # only the families not written are retried
    assert [e.name for e in again if e.key in {x.key for x in entries}] == \
        [e.name for e in entries]



def test_event_labels_close_in_time_share_one_label():
    from slipgen.plot import _event_labels

    marks = [(1.0, "TD_R"), (1.0005, "TD_L"), (2.0, "LO_R"), (2.0, "LO_L"), (3.0, "Apex")]
    assert _event_labels(marks, 0.01) == [(1.0, "TD_R/TD_L"), (2.0, "LO_L/LO_R"),
                                          (3.0, "Apex")]


def test_branch_figure_axes_have_no_round_off_noise():
    import numpy as np

    from slipgen.plot import _denoise

    assert np.all(_denoise(np.array([1e-16, -3e-14, 2e-12])) == 0)
    v = np.array([0.0, 0.3, 1e-16])
    assert np.array_equal(_denoise(v), v)


def test_families_of_one_level_on_two_processes_are_the_ones_found_on_one(compiled):
    """The atlas's switching levels run on forked workers: the same families, named the same,
    in the same order, the same orbits (to the continuation's tolerances)."""
    import numpy as np

    cm = compiled("extended_slip_biped")
    kw = dict(depth=1, max_points=30, branch_points=8, ds_max=0.05)
    one = build_atlas(cm, "HP", (1.15, 1.3), workers=1, **kw)
    two = build_atlas(cm, "HP", (1.15, 1.3), workers=2, **kw)
    assert len(one) >= 4 and [e.name for e in one] == [e.name for e in two]
    for a, b in zip(one, two):
        assert len(a.branch.points) == len(b.branch.points)
        xa, xb = (np.array(list(e.branch.points[-1].apex.values())) for e in (a, b))
        assert np.max(np.abs(xa - xb)) < 1e-6


def test_an_orbit_found_by_seed_starts_a_family_of_the_atlas(compiled, tmp_path):
    """`atlas --start ORBIT`: a walking orbit (found without a hand-made seed, issue 15)
    starts a family of its own, continued in dx both ways to its physical ends and named
    by its footfalls (W: no flight phase); it is written and resumed like any family."""
    import numpy as np

    from slipgen.orbit import apex_state, orbit_solver

    cm = compiled("extended_slip_biped")
    m = cm.model
    walk = orbit_solver(cm, "events:TD_L LO_R Apex swap")
    p = np.array(m.param_vector(), float)
    prob, w0 = walk.from_state(apex_state(m, {"y": 0.97, "dx": 0.3, "dalpha_L": 1.1}, p), p)
    seed = walk.solve(w0, prob, p, {"dx": 0.3})
    kw = dict(depth=0, max_points=4, branch_points=40, ds_max=0.05, out=tmp_path / "a",
              seeds=(seed,))
    entries = build_atlas(cm, "HP", (1.05, 1.1), **kw)
    w = next(e for e in entries if e.parent == "seed")
    assert w.name.startswith("W") and w.classification["flight"] is False
    dx = [q.apex["dx"] for q in w.branch.points]
    assert min(dx) == pytest.approx(0.248, abs=0.003)
    assert max(dx) == pytest.approx(0.394, abs=0.003)
    assert "foot height L before its touchdown" in w.branch.stop_reason
    assert "contact force" in w.branch.stop_reason
    again = build_atlas(cm, "HP", (1.05, 1.1), **kw)          # resumed from the files
    w2 = next(e for e in again if e.parent == "seed")
    assert w2.name == w.name and len(w2.branch.points) == len(w.branch.points)


def test_an_atlas_resumes_only_the_options_it_was_computed_with(tmp_path, capsys):
    """A second `slipgen atlas` on the same --out with the same options resumes (the same
    families); with other options (here y_max) it is refused, exit 2, naming the difference,
    and the directory is left as it was; a directory of other files is not taken for one."""
    from slipgen.cli import main

    out = tmp_path / "a"
    args = ["atlas", "nc_hopper", "--gait", "HP", "--depth", "0", "--y-min", "1.1", "--y-max",
            "1.2", "--max-points", "4", "--workers", "1", "--json", "--out", str(out)]
    assert main(args) == 0
    first = json.loads(capsys.readouterr().out)
    files = sorted(p.name for p in out.iterdir())
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["branches"] == first["branches"]
    bad = [a if a != "1.2" else "1.25" for a in args]
    assert main(bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds an atlas computed with other options (y_max 1.2 there, " \
        "1.25 here)" in err[0]
    assert sorted(p.name for p in out.iterdir()) == files
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.json").write_text("{}")
    assert main(args[:-1] + [str(other)]) == 2
    assert "holds files but no atlas_options.json" in capsys.readouterr().err
