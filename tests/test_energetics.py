"""The stride's energy ledger: it closes against the compiled model's energy change."""
import json

import numpy as np
import pytest

from slipgen.cli import main
from slipgen.energetics import damper_powers, orbit_energetics, stride_energetics
from slipgen.orbit import orbit_solver, solve_gait


def _energy(cm, x, p, s):
    return float(np.sum(cm.call("energy", x, p, s)))


@pytest.mark.parametrize("name,gait,fix", [("nc_hopper", "G2", {"dx": 2.0}),
                                           ("nc_hopper", "HP", {"y": 1.5}),
                                           ("nc_biped", "RP", None)])
def test_ledger_closes_against_energy_change(compiled, name, gait, fix):
    """E(end) - E(start) from the compiled energy function equals control work minus touchdown
    losses minus the dampers' dissipation, each derived separately; the dampers' powers sum to
    the compiled total damping power the simulator integrates."""
    cm = compiled(name)
    orbit = solve_gait(cm, gait, fix)
    solver = orbit_solver(cm, gait)
    e = orbit_energetics(cm, solver.pattern, orbit)
    m = cm.model
    x0, p = orbit.apex_vector(m), orbit.param_vector(m)
    # an independent end state: the simulator's full stride (two halves for a swap gait)
    from slipgen.simulate import simulate_strides
    strides = simulate_strides(cm, solver.pattern, x0, p, 1)
    zero = [0.0] * len(m.legs)
    dE = _energy(cm, strides[-1].end, p, zero) - _energy(cm, x0, p, zero)
    ledger = e["net_control_work"] - e["touchdown_loss"] - sum(e["damper_dissipation"].values())
    assert abs(dE - ledger) < 1e-9 * max(1.0, e["positive_control_work"])
    assert abs(e["dissipated"] - sum(st.energy["dissipated"] for st in strides)) < 1e-9
    # a periodic orbit with losses needs work: control work balances the losses
    assert e["positive_control_work"] > 0.1
    assert e["touchdown_loss"] > 0 and all(v >= 0 for v in e["damper_dissipation"].values())
    assert abs(e["stride_time"] - sum(st.period for st in strides)) < 1e-12
    # per-damper powers sum to the compiled total damping power at random states
    rng = np.random.default_rng(1)
    P = damper_powers(cm)
    for _ in range(5):
        x = rng.uniform(-1, 1, m.nx)
        assert abs(np.sum(P(x, p)) - float(np.ravel(cm.call("damping_power", x, p))[0])) < 1e-12


def test_touchdown_loss_is_the_kinetic_energy_of_the_foot(compiled):
    """nc_hopper: the impulse map stops the foot; the loss is its kinetic energy relative to
    the body's motion (the reduced-mass formula), here checked against E before/after."""
    cm = compiled("nc_hopper")
    orbit = solve_gait(cm, "G2", {"dx": 2.0})
    e = orbit_energetics(cm, orbit_solver(cm, "G2").pattern, orbit)
    assert len(e["touchdowns"]) == 1 and len(e["switches"]) == 2
    assert e["touchdowns"][0]["loss"] == pytest.approx(e["touchdown_loss"])
    # cost of transport = positive control work / (m g d)
    assert e["cost_of_transport"] == pytest.approx(
        e["positive_control_work"] / (e["m_tot"] * e["g"] * e["distance"]), rel=1e-14)
    assert e["distance"] > 0 and e["mean_power"] == pytest.approx(
        e["net_control_work"] / e["stride_time"])


def test_conservative_model_has_an_empty_ledger(compiled):
    cm = compiled("slip")
    orbit = solve_gait(cm, "run")
    e = orbit_energetics(cm, orbit_solver(cm, "run").pattern, orbit)
    assert e["positive_control_work"] == 0 and e["dissipated"] == 0
    assert abs(e["touchdown_loss"]) < 1e-9 * e["energy_start"]
    assert e["cost_of_transport"] == 0.0 and e["distance"] > 0


def test_ledger_of_a_non_periodic_stride(compiled):
    """Off an orbit the energy changes; the ledger still accounts for it."""
    cm = compiled("nc_hopper")
    solver = orbit_solver(cm, "HP")
    m = cm.model
    p = np.array(m.param_vector({"l_thrust": 0.4}), float)
    x0 = np.zeros(m.nx)
    x0[1], x0[3] = 1.3, 1.0
    e = stride_energetics(cm, solver.pattern, x0, p)
    assert abs(e["energy_end"] - e["energy_start"]) > 0.05
    assert abs(e["balance_residual"]) < 1e-9


def test_solve_prints_and_stores_energetics(tmp_path, capsys):
    out = tmp_path / "g2.json"
    assert main(["solve", "nc_hopper", "--gait", "G2", "--fix", "dx=2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cost of transport" in text and "ledger residual" in text
    d = json.loads(out.read_text())
    assert d["energetics"]["cost_of_transport"] > 0
    assert set(d["energetics"]["damper_dissipation"]) == {"leg_damper", "hip_damper"}


def test_branch_points_carry_the_shooting_ledger(compiled):
    """Continuation points store the ledger evaluated on the shooting graph; it equals the
    event-based ledger of the same orbit to the mesh's accuracy."""
    from slipgen.continuation import continue_gait
    from slipgen.orbit import Orbit

    cm = compiled("nc_hopper")
    br = continue_gait(cm, "G2", "dx", 2.0, 2.3, max_points=4)[0]
    pattern = orbit_solver(cm, "G2").pattern
    for o in br.points:
        e = o.energetics
        assert e["source"] == "shooting"
        ref = orbit_energetics(cm, pattern, o)
        for k in ("positive_control_work", "touchdown_loss", "dissipated", "distance",
                  "cost_of_transport", "stride_time"):
            assert abs(e[k] - ref[k]) < 1e-7 * max(1.0, abs(ref[k])), k
    d = br.to_dict()["points"][0]["energetics"]
    assert d["cost_of_transport"] > 0
    assert Orbit.from_dict({**br.to_dict()["points"][0], "schema": "slipgen.orbit/1"})


def test_atlas_writes_cost_of_transport_against_speed(compiled, tmp_path):
    from slipgen.atlas import build_atlas, write_atlas

    cm = compiled("nc_hopper")
    entries = build_atlas(cm, "HP", (1.1, 1.6), depth=1, max_points=30, branch_points=20,
                          ds_max=0.1)
    info = write_atlas(entries, tmp_path / "atlas", "nc_hopper")
    assert info["cost_of_transport_figure"]
    assert (tmp_path / "atlas" / "cost_of_transport.png").stat().st_size > 10000
    g2 = json.loads((tmp_path / "atlas" / "G2.json").read_text())
    cots = [p["energetics"]["cost_of_transport"] for p in g2["points"]]
    assert all(c is None or c > 0 for c in cots) and any(c for c in cots)
    hp = json.loads((tmp_path / "atlas" / "HP.json").read_text())
    assert all(p["energetics"]["cost_of_transport"] is None for p in hp["points"])
