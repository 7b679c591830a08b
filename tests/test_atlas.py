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


@pytest.mark.parametrize("osc,retr,pattern,name", [
    (1, False, "hop", "G1"), (1, True, "hop", "G2"), (2, False, "hop", "G3"),
    (3, True, "hop", "G6"), (1, True, "single_stance", "R2")])
def test_thesis_naming(osc, retr, pattern, name):
    assert gait_name(None, pattern, {"swing_oscillations": osc, "retraction": retr}) == name
