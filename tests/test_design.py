"""Pantograph design: modal conditions, decoupling, frequencies, CMA-ES reproducibility, CLI."""
import json

import numpy as np
import pytest

from slipgen.cli import main
from slipgen.design.optimize import design
from slipgen.design.pantograph import (FREQ_KEYS, PARAMETER_NAMES, analysis, full_parameters,
                                       modal_residuals, reaches_targets, slip_targets,
                                       target_errors)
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
    from slipgen.design.pantograph import reading

    A = analysis()
    par = full_parameters(KEY)
    p = A.pvec(reading("thesis").model_parameters(par), 9.81)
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


def test_table_4_3_under_the_thesis_reading_gives_table_4_2():
    """k_rot = k_lin l_tot^2, b_rot = b_lin l_tot^2, frequencies in sqrt(g / l_tot): the model's
    own M and elastic Hessian give issue 19's figures (and Table 4.2 to its rounding)."""
    r = analysis().frequencies(TABLE_4_3, 9.81, "thesis")
    rad = {"swing_alpha": 20.50, "swing_l": 59.94, "stance_alpha": 6.72, "stance_l": 21.51}
    dim = {"swing_alpha": 3.144, "swing_l": 9.19, "stance_alpha": 1.031, "stance_l": 3.300}
    for k in FREQ_KEYS:
        assert r["frequencies_rad_s"][k] == pytest.approx(rad[k], rel=5e-3)
        assert r["frequencies_dimensionless"][k] == pytest.approx(dim[k], rel=5e-3)
    assert r["damping_ratio_swing_alpha"] == pytest.approx(0.1504, rel=5e-3)
    table_4_2 = {"swing_alpha": 3.16, "stance_alpha": 1.03, "stance_l": 3.37}
    for k, v in table_4_2.items():                   # the printed optimum, within 2.1 %
        assert r["frequencies_dimensionless"][k] == pytest.approx(v, rel=0.021)
    assert r["damping_ratio_swing_alpha"] == pytest.approx(0.1506, rel=2e-3)
    assert r["joint_stiffness_N_m_per_rad"] == pytest.approx(8.8993 * 0.2308 ** 2, rel=1e-12)
    # the length scale is l_tot: reading it at l_0 gives issue 19's 2.51 / 7.33 / 0.82 / 2.63
    s = (TABLE_4_3["l_0"] / 0.2308) ** 2
    at_l0 = analysis().frequencies(dict(TABLE_4_3, k_lin=8.8993 * s, b_lin=0.1306 * s), 9.81,
                                   "thesis")["frequencies_rad_s"]
    unit_l0 = np.sqrt(9.81 / TABLE_4_3["l_0"])
    for k, v in zip(FREQ_KEYS, (2.51, 7.33, 0.82, 2.63)):
        assert at_l0[k] / unit_l0 == pytest.approx(v, rel=5e-3)


def test_stance_frequencies_by_the_null_space_of_the_foot_constraint():
    """Independent route for stance: the pinned-foot motions are the null space N of the toe
    Jacobian (4 x 2); eig(N^T K N, N^T M N) must give the stance pair of the Phi reduction."""
    import scipy.linalg as sl

    from slipgen.design.pantograph import reading

    A = analysis()
    p = A.pvec(reading("thesis").model_parameters(TABLE_4_3), 9.81)
    q = A.rest_configuration(p)
    M = np.asarray(A._M(q, p, [0.0]), float)
    K = np.asarray(A._K(q, p, [0.0]), float)
    N = sl.null_space(np.asarray(A._Jtoe(q, p, [0.0]), float))
    w = np.sqrt(sl.eigh(N.T @ K @ N, N.T @ M @ N, eigvals_only=True))
    got = A.frequencies(TABLE_4_3, 9.81, "thesis")["frequencies_rad_s"]
    assert sorted(w) == pytest.approx(sorted([got["stance_alpha"], got["stance_l"]]), rel=1e-10)


def test_table_4_3_under_si_gives_todays_values():
    r = analysis().frequencies(TABLE_4_3, 9.81, "si")
    want = {"swing_alpha": 12.63, "swing_l": 36.94, "stance_alpha": 4.142, "stance_l": 13.26}
    for k in FREQ_KEYS:
        assert r["frequencies_dimensionless"][k] == pytest.approx(want[k], rel=1e-3)
    assert r["damping_ratio_swing_alpha"] == pytest.approx(0.652, rel=1e-3)
    assert "sqrt(g / l_0)" in r["frequency_unit"]


def test_damping_ratio_from_the_models_dampers_is_the_proportional_formula():
    """zeta from the Rayleigh Hessian, v^T D v / (2 omega v^T M v), equals (b/k) omega / 2."""
    for units in ("thesis", "si"):
        r = analysis().frequencies(TABLE_4_3, 9.81, units)
        zeta = TABLE_4_3["b_lin"] / TABLE_4_3["k_lin"] * r["frequencies_rad_s"]["swing_alpha"] / 2
        assert r["damping_ratio_swing_alpha"] == pytest.approx(zeta, rel=1e-12)


def test_shorter_swing_leg_raises_the_swing_angle_frequency():
    """Folding the swing leg to 0.7 l_0 lowers its inertia about the hip (K_jj unchanged): the
    swing angle mode stiffens, stance modes are untouched; at l_0 nothing changes."""
    A = analysis()
    base = A.frequencies(TABLE_4_3)["frequencies_rad_s"]
    same = A.frequencies(TABLE_4_3, swing_length=TABLE_4_3["l_0"])["frequencies_rad_s"]
    short = A.frequencies(TABLE_4_3, swing_length=0.7 * TABLE_4_3["l_0"])["frequencies_rad_s"]
    assert same == pytest.approx(base, rel=1e-13)
    assert short["swing_alpha"] > 1.05 * base["swing_alpha"]
    for k in ("stance_alpha", "stance_l"):
        assert short[k] == pytest.approx(base[k], rel=1e-13)


def test_seeded_small_cmaes_reaches_the_targets_under_the_thesis_reading():
    r = design(seed=2, popsize=20, max_generations=40)
    assert r.units == "thesis"
    e = target_errors(r.achieved, r.targets)
    assert abs(e["swing_alpha"]) <= 0.01
    assert abs(e["stance_alpha"]) <= 0.03 and abs(e["stance_l"]) <= 0.03
    assert reaches_targets(e)
    assert all(abs(v) < 1e-9 for v in modal_residuals(r.parameters).values())
    assert r.decoupling < 1e-9
    from slipgen.design.pantograph import BOUNDS
    assert all(BOUNDS[k][0] <= v <= BOUNDS[k][1] for k, v in r.key.items())


def test_stiffness_study_marks_points_outside_the_box_instead_of_clamping():
    from slipgen.design.report import stiffness_study

    best = design(seed=2, popsize=12, max_generations=6, fixed={"k_lin": 9.5})
    rows = stiffness_study(best, 2, 4, 12, factors=(0.9, 1.0, 1.1))
    assert [r["k_lin"] for r in rows] == pytest.approx([8.55, 9.5, 10.45], rel=1e-12)
    assert [r["outside_table_4_1"] for r in rows] == [False, False, True]
    assert rows[2]["result"].key["k_lin"] == pytest.approx(10.45, rel=1e-12)
    for r in rows:                        # m_tot and l_tot fixed at the optimum (thesis 4.5)
        assert r["result"].key["m_tot"] == best.key["m_tot"]
        assert r["result"].key["l_tot"] == best.key["l_tot"]
    with pytest.raises(ModelError, match="outside its bounds"):
        design(seed=2, popsize=12, max_generations=2, fixed={"k_lin": 10.45})


def test_cli_evaluate_table_4_3(tmp_path, capsys):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({**TABLE_4_3, "g": 9.81}))
    assert main(["design", "pantograph", "--evaluate", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["units"] == "thesis" and "sqrt(g / l_tot)" in d["frequency_unit"]
    assert d["frequencies_dimensionless"]["swing_alpha"] == pytest.approx(3.144, rel=1e-3)
    assert main(["design", "pantograph", "--evaluate", str(f), "--units", "si", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["frequencies_rad_s"]) == set(FREQ_KEYS)
    assert d["units"] == "si" and "sqrt(g / l_0)" in d["frequency_unit"]
    # SI reading (k in N m/rad): not Table 4.2's 3.16 (MODELS.md), ~12.6 instead
    assert d["frequencies_dimensionless"]["swing_alpha"] == pytest.approx(12.63, rel=1e-2)
    f.write_text(json.dumps({k: v for k, v in TABLE_4_3.items() if k != "m_foot"}))
    assert main(["design", "pantograph", "--evaluate", str(f)]) == 2
    assert "lacks m_foot" in capsys.readouterr().err


def test_cli_design_writes_files_and_evaluates_its_own_design(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(["design", "pantograph", "--out", str(out), "--generations", "5", "--popsize",
                 "12", "--no-study", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["units"] == "thesis" and "l_tot" in d["unit_convention"]
    assert set(d["parameters"]) == set(PARAMETER_NAMES)
    assert set(d["achieved"]) == set(FREQ_KEYS) | {"damping_ratio"}
    assert (out / "allometry.png").exists() and not (out / "stiffness_study.png").exists()
    assert "Units: thesis" in (out / "design.md").read_text()
    # --evaluate takes design.json as written and reproduces its frequencies
    assert main(["design", "pantograph", "--evaluate", str(out / "design.json"), "--json"]) == 0
    e = json.loads(capsys.readouterr().out)
    assert e["units"] == "thesis"
    for k in FREQ_KEYS:
        assert e["frequencies_dimensionless"][k] == pytest.approx(d["achieved"][k], rel=1e-12)
    assert e["damping_ratio_swing_alpha"] == pytest.approx(d["achieved"]["damping_ratio"],
                                                           rel=1e-12)
    # a conflicting --units is refused in one line, exit 2
    assert main(["design", "pantograph", "--evaluate", str(out / "design.json"),
                 "--units", "si"]) == 2
    err = capsys.readouterr().err
    assert "states units 'thesis'" in err and "Traceback" not in err


def test_swing_length_study_small(tmp_path):
    from slipgen.design.swing import swing_length_study, write_swing_study

    st = swing_length_study(slip_targets(), seed=2, popsize=12, generations=8,
                            ratios=(1.0, 0.7), steps=1)
    assert st["units"] == "thesis" and len(st["rows"]) == 2
    for row in st["rows"]:
        ks = [t["k_lin"] for t in row["trials"]]
        assert ks[-1] == 10.0                   # the box's top is always tried first
        if row["least_k_lin"] is not None:
            assert any(t["reaches_targets"] and t["k_lin"] == row["least_k_lin"]
                       for t in row["trials"])
    d = write_swing_study(st, tmp_path)
    assert (tmp_path / "swing_study.png").exists() and "sigma 0.7" in d["summary"]


def test_matched_nc_hopper_has_the_pantographs_frequencies():
    from slipgen.design.transfer import matched_nc_hopper

    par = full_parameters(KEY)
    for units in ("thesis", "si"):
        nc = matched_nc_hopper(par, 9.81, units)
        got = slip_targets("nc_hopper", nc)
        want = analysis().frequencies(par, 9.81, units)
        unit = np.sqrt(9.81 / par["l_0"])     # the hopper's rest length is the pantograph's l_0
        for k in ("swing_alpha", "stance_alpha", "stance_l"):
            assert got[k] == pytest.approx(want["frequencies_rad_s"][k] / unit, rel=1e-10)
        assert got["damping_ratio_swing_alpha"] == pytest.approx(
            want["damping_ratio_swing_alpha"], rel=1e-10)
