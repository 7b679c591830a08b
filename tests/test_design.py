"""Pantograph design: modal conditions, decoupling, frequencies, CMA-ES reproducibility, CLI."""
import json

import numpy as np
import pytest

from slipgen.cli import main
from slipgen.design.optimize import design
from slipgen.design.pantograph import (FREQ_KEYS, PARAMETER_NAMES, analysis, full_parameters,
                                       modal_residuals, slip_targets)
from slipgen.errors import ModelError

KEY = dict(m_tot=0.4394, eta=0.4031, l_tot=0.2308, gamma=0.7645, epsilon=0.86, beta=0.426,
           k_lin=8.8993, b_over_k=0.01467)
TABLE_4_3 = {"m_trunk": 0.2623, "m_thigh": 0.0472, "m_shank": 0.1224, "m_foot": 0.0075,
             "l_thigh": 0.0500, "l_shank": 0.1154, "l_foot": 0.0654, "k_lin": 8.8993,
             "b_lin": 0.1306, "beta": 0.4260, "alpha": 0.2706, "l_0": 0.1985}


def test_slip_targets_are_table_3_1():
    t = slip_targets("nc_hopper")
    assert t["swing_alpha"] == pytest.approx(np.sqrt(10))             # sqrt(k_a / (m_f l0^2))
    assert t["swing_l"] == pytest.approx(10.0)                         # sqrt(k_l / m_f)
    assert t["stance_alpha"] == pytest.approx(np.sqrt(1 / 0.9))        # sqrt(k_a / (m_b l0^2))
    assert t["stance_l"] == pytest.approx(np.sqrt(10 / 0.9))           # sqrt(k_l / m_b)
    assert t["damping_ratio_swing_alpha"] == pytest.approx(0.1581, abs=1e-4)


def test_modal_conditions_and_decoupling_hold_for_derived_sets():
    par = full_parameters(KEY)
    assert all(abs(v) < 1e-14 for v in modal_residuals(par).values())
    assert analysis().decoupling(par) < 1e-12
    # Table 4.3's printed set satisfies the same conditions to its rounding
    assert all(abs(v) < 1e-4 for v in modal_residuals(TABLE_4_3).values())


def test_breaking_a_modal_condition_couples_the_task_space():
    par = full_parameters(KEY)
    bad = dict(par, m_foot=par["m_foot"] * 1.5)
    assert analysis().decoupling(bad) > 1e-3


@pytest.mark.parametrize("change,reason", [
    ({"beta": 1.9, "k_lin": 9.0}, "k2 = alpha k_lin"),
    ({"eta": 0.95}, "outside"),
    ({"gamma": 0.93, "eta": 0.1}, None),
])
def test_invalid_key_sets_rejected_with_reason(change, reason):
    key = dict(KEY, **change)
    if reason is None:
        full_parameters(key)                            # a valid corner of the box
        return
    with pytest.raises(ModelError, match=reason):
        full_parameters(key)


def test_swing_frequencies_equal_task_space_formula():
    """Independent route: for a decoupled leg the swing frequencies are sqrt(K_ii / M_ii) of the
    task-space inertia and stiffness (body fixed), like the SLIP's sqrt(k_a / I) and
    sqrt(k_l / m)."""
    A = analysis()
    par = full_parameters(KEY)
    p = A.pvec(par, 9.81)
    q = A.rest_configuration(p)
    M = np.asarray(A._M(q, p, [0.0]), float)[2:, 2:]
    K = np.asarray(A._K(q, p, [0.0]), float)[2:, 2:]
    Jt = np.asarray(A._Jtask(q, p, [0.0]), float)[:, 2:]
    Ji = np.linalg.inv(Jt)
    Mt, Kt = Ji.T @ M @ Ji, Ji.T @ K @ Ji
    assert abs(Mt[0, 1]) < 1e-12 * np.sqrt(Mt[0, 0] * Mt[1, 1])
    w = A.frequencies(par)["frequencies_rad_s"]
    assert w["swing_alpha"] == pytest.approx(np.sqrt(Kt[0, 0] / Mt[0, 0]), rel=1e-10)
    assert w["swing_l"] == pytest.approx(np.sqrt(Kt[1, 1] / Mt[1, 1]), rel=1e-10)


def test_cmaes_design_is_reproducible_and_satisfies_conditions():
    a = design(seed=3, popsize=20, max_generations=8)
    b = design(seed=3, popsize=20, max_generations=8)
    assert a.key == b.key and a.cost == b.cost
    assert all(abs(v) < 1e-12 for v in a.modal_residuals.values())
    assert a.decoupling < 1e-10
    c = design(seed=4, popsize=20, max_generations=8)
    assert c.key != a.key


def test_cli_evaluate_table_4_3(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({**TABLE_4_3, "g": 9.81}))
    assert main(["design", "pantograph", "--evaluate", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["frequencies_rad_s"]) == set(FREQ_KEYS)
    assert "sqrt(g / l_0)" in d["frequency_unit"]
    # SI reading (k in N m/rad): not Table 4.2's 3.16 (MODELS.md), ~12.6 instead
    assert d["frequencies_dimensionless"]["swing_alpha"] == pytest.approx(12.63, rel=1e-2)
    f.write_text(json.dumps({k: v for k, v in TABLE_4_3.items() if k != "m_foot"}))
    assert main(["design", "pantograph", "--evaluate", str(f)]) == 2
    assert "lacks m_foot" in capsys.readouterr().err


def test_cli_design_writes_files(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["design", "pantograph", "--out", str(out), "--generations", "5", "--popsize",
                 "12", "--no-study", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["parameters"]) == set(PARAMETER_NAMES)
    assert set(d["achieved"]) == set(FREQ_KEYS) | {"damping_ratio"}
    assert (out / "stiffness_study.png").exists() and (out / "allometry.png").exists()


def test_matched_nc_hopper_has_the_pantographs_frequencies():
    from slipgen.design.transfer import matched_nc_hopper

    par = full_parameters(KEY)
    nc = matched_nc_hopper(par, 9.81)
    got = slip_targets("nc_hopper", nc)
    want = analysis().frequencies(par, 9.81)
    w = want["frequencies_dimensionless"]
    for k in ("swing_alpha", "stance_alpha", "stance_l"):
        assert got[k] == pytest.approx(w[k], rel=1e-10)
    assert got["damping_ratio_swing_alpha"] == pytest.approx(
        want["damping_ratio_swing_alpha"], rel=1e-10)
