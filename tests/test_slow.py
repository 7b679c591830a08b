"""Long reproductions of the thesis (run with `make test-slow` or `pytest -m slow`)."""
import numpy as np
import pytest

from slipgen.atlas import build_atlas
from slipgen.continuation import continue_gait

pytestmark = pytest.mark.slow


def test_extended_slip_hopper_atlas_finds_g1_to_g6(compiled):
    """Thesis 3.5.2: HP from l_0 to full compression; the families leaving its first six
    bifurcations are G1-G6 (odd without, even with swing-leg retraction; 1, 2, 3 oscillations)."""
    cm = compiled("extended_slip_hopper")
    entries = build_atlas(cm, "HP", (1.001, 5.6), depth=1, max_points=400, branch_points=60,
                          ds_max=0.03)
    # the atlas follows period doublings too: their families (x2) come besides, each from a
    # multiplier through -1; the branch points' families are the thesis's six
    bp = [e for e in entries[1:] if e.bifurcation["type"] == "branch_point"]
    assert entries[0].name == "HP" and [e.name for e in bp] == ["G1", "G2", "G3", "G4", "G5",
                                                                "G6"]
    assert all(e.name.endswith("x2") and e.bifurcation["type"] == "period_doubling"
               for e in entries[1:] if e not in bp)
    ys = [e.bifurcation["value"] for e in bp]
    assert np.all(np.diff(ys) > 0) and 1.1 < ys[0] < 1.15
    assert 5.3 < entries[0].branch.values("y").max() < 5.56       # k / (2 m g) = 5.56


def test_nc_hopper_g2_reaches_thesis_speed_and_thrust(compiled):
    """Thesis 3.5.2: G2 from HP at y = 1.21, up to dx = 18.04 with l_thrust = 4.37."""
    cm = compiled("nc_hopper")
    brs = continue_gait(cm, "HP", "y", 1.15, 1.3, switch=True, max_points=400, ds_max=1.0)
    fwd = max(brs[1:], key=lambda b: b.values("dx")[-1])
    dx, lt = fwd.values("dx"), fwd.values("l_thrust")
    assert dx.max() > 18.04
    assert np.interp(18.04, dx, lt) == pytest.approx(4.37, rel=0.02)
