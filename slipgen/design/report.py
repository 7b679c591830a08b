"""Files and figures of `slipgen design pantograph` (thesis Tables 4.2/4.3, Figs. 4.3-4.6)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import write_json
from .pantograph import BOUNDS, DEFAULT_UNITS, FREQ_KEYS, G_SI, PARAMETER_NAMES, READINGS, \
    TABLE_4_2, TOLERANCES, analysis, key_from_parameters, reaches_targets, reading, table_4_3, \
    target_errors

# Kilbourne and Hoffman 2013 (PLoS One 8(11):e78392), as quoted by the thesis (4.6): leg length
# scales with body mass^0.4 and leg mass with body mass^1.0. The thesis gives no intercepts, so
# the lines are drawn through the designed leg (their slopes are the published result).
ALLOMETRY = {"leg_length_exponent": 0.4, "leg_mass_exponent": 1.0,
             "source": "Kilbourne & Hoffman 2013, PLoS One 8(11):e78392 (exponents via thesis 4.6)"}


def result_dict(r) -> dict:
    R = reading(r.units)
    ach = r.achieved
    achieved = dict(ach["frequencies_dimensionless"])
    achieved["damping_ratio"] = ach["damping_ratio_swing_alpha"]
    targets = {k: r.targets[k] for k in FREQ_KEYS}
    targets["damping_ratio"] = r.targets["damping_ratio_swing_alpha"]
    errors = target_errors(ach, r.targets)
    return {"units": R.name, "unit_convention": R.describe(r.g), "g": r.g,
            "parameters": {k: float(r.parameters[k]) for k in PARAMETER_NAMES},
            "joint_parameters": {"k_lin": ach["joint_stiffness_N_m_per_rad"],
                                 "b_lin": ach["joint_damping_N_m_s_per_rad"],
                                 "units": "N m/rad, N m s/rad (the model file's k_lin, b_lin)"},
            "key_parameters": {k: float(v) for k, v in r.key.items()},
            "targets": targets, "achieved": achieved, "relative_errors": errors,
            "tolerances": TOLERANCES, "reaches_targets": reaches_targets(errors),
            "swing_length_ratio": r.swing_ratio,
            "frequencies_rad_s": ach["frequencies_rad_s"], "frequency_unit": ach["frequency_unit"],
            "cost": r.cost, "decoupling": r.decoupling, "modal_residuals": r.modal_residuals,
            "seed": r.seed, "evaluations": r.evaluations}


def thesis_comparison(best, seed: int = 1, popsize: int = 100, generations: int = 60) -> dict:
    """Beside Tables 4.2/4.3: Table 4.3's set evaluated in the design's reading, and the
    optimum CMA-ES reaches started at Table 4.3's key set with a small step (0.02 of the box):
    how far the printed set is from an optimum of this cost, parameter by parameter."""
    from .optimize import design
    from .pantograph import cost

    printed = table_4_3()
    key = key_from_parameters(printed)
    ach = analysis().frequencies(printed, best.g, best.units)
    c = cost(ach, best.targets)
    near = design(best.targets, seed, popsize, generations, units=best.units, x0=key,
                  sigma0=0.02)
    return {"table_4_2": TABLE_4_2, "table_4_3_key": key,
            "table_4_3_evaluated": {**ach["frequencies_dimensionless"],
                                    "damping_ratio": ach["damping_ratio_swing_alpha"],
                                    "cost": c, "relative_errors": target_errors(ach, best.targets),
                                    "reaches_targets": reaches_targets(
                                        target_errors(ach, best.targets))},
            "refined_from_table_4_3": {"key_parameters": near.key, "cost": near.cost,
                                       "relative_change": {k: near.key[k] / key[k] - 1
                                                           for k in key},
                                       "reaches_targets": reaches_targets(
                                           target_errors(near.achieved, near.targets))},
            "optimum_relative_to_table_4_3": {k: best.key[k] / key[k] - 1 for k in key}}


STUDY_FACTORS = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)


def stiffness_study(best, seed: int, generations: int, popsize: int = 100,
                    factors=STUDY_FACTORS, progress: bool = False) -> list[dict]:
    """Figs. 4.3-4.5: k_lin fixed at factors of the optimum, with m_tot and l_tot fixed at the
    optimum too (thesis 4.5: eta, gamma, epsilon, beta, b/k free), re-optimised. A k_lin outside
    Table 4.1's [2, 10] is not clamped: the study's k_lin box is widened to hold every point
    (k2 = alpha k_lin is then bounded by the same widened box) and the row says so."""
    from .optimize import design

    k0 = best.key["k_lin"]
    lo, hi = BOUNDS["k_lin"]
    ks = [f * k0 for f in factors]
    box = {"k_lin": (min(lo, *ks), max(hi, *ks))}
    rows = []
    for f, k in zip(factors, ks):
        fixed = {"k_lin": k, "m_tot": best.key["m_tot"], "l_tot": best.key["l_tot"]}
        r = best if f == 1.0 else design(best.targets, seed, popsize, generations, fixed=fixed,
                                         units=best.units, swing_ratio=best.swing_ratio,
                                         bounds=box)
        rows.append({"k_factor": f, "k_lin": k, "outside_table_4_1": not lo <= k <= hi,
                     "k_lin_box": list(box["k_lin"]), "result": r})
    return rows


def study_dict(rows) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "result"} | result_dict(row["result"])
            for row in rows]


def write_design(best, study, out: Path, comparison: dict | None = None) -> dict:
    """design.json, design.md, stiffness_study.png (when `study` has rows), allometry.png;
    with `comparison` (thesis_comparison) the columns of Tables 4.2/4.3 beside the design."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    R = reading(best.units)
    data = result_dict(best)
    data["stiffness_study"] = study_dict(study)
    data["allometry"] = ALLOMETRY
    if comparison is not None:
        data["thesis_comparison"] = comparison
    write_json(out / "design.json", data)
    lines = [f"Units: {data['unit_convention']}.", "",
             "| parameter | value | unit |", "|---|---|---|"]
    units = {"l_0": "m", "k_lin": R.stiffness_unit, "b_lin": R.damping_unit, "beta": "1",
             "alpha": "1"}
    for k, v in data["parameters"].items():
        lines.append(f"| {k} | {v:.4f} | {units.get(k, 'kg' if k.startswith('m_') else 'm')} |")
    lines += ["", f"Joint springs in the model file: k = {data['joint_parameters']['k_lin']:.5g} "
              f"N m/rad, b = {data['joint_parameters']['b_lin']:.5g} N m s/rad.", "",
              "| frequency | target | achieved | error | achieved rad/s |", "|---|---|---|---|---|"]
    for k in FREQ_KEYS:
        lines.append(f"| {k} | {data['targets'][k]:.4g} | {data['achieved'][k]:.4g} | "
                     f"{100 * data['relative_errors'][k]:+.2f}% | "
                     f"{data['frequencies_rad_s'][k]:.4g} |")
    lines.append(f"| damping ratio (swing angle) | {data['targets']['damping_ratio']:.4g} | "
                 f"{data['achieved']['damping_ratio']:.4g} | "
                 f"{100 * data['relative_errors']['damping_ratio']:+.2f}% | |")
    verdict = "reaches" if data["reaches_targets"] else "does NOT reach"
    lines.append(f"\nDimensionless unit: {data['frequency_unit']}. Cost (4.26): "
                 f"{best.cost:.4g}; {verdict} the targets (swing angle within 1 %, stance "
                 f"within 3 %). Largest modal-condition residual "
                 f"{max(abs(v) for v in best.modal_residuals.values()):.1e}. Task-space "
                 f"decoupling |M_al|/sqrt(M_aa M_ll): {best.decoupling:.2e}.")
    if comparison is not None:
        t3, ref = comparison["table_4_3_evaluated"], comparison["refined_from_table_4_3"]
        lines += ["", f"Beside the thesis ({R.name} units):", "",
                  "| | target | Table 4.2 | Table 4.3's set, evaluated | this design |",
                  "|---|---|---|---|---|"]
        for k in (*FREQ_KEYS, "damping_ratio"):
            lines.append(f"| {k} | {data['targets'][k]:.4g} | {TABLE_4_2[k]:.4g} | "
                         f"{t3[k]:.4g} | {data['achieved'][k]:.4g} |")
        lines.append(f"| cost (4.26) | 0 | | {t3['cost']:.3g} | {best.cost:.3g} |")
        lines += ["", "| key parameter | Table 4.3 | this design | nearest optimum to Table 4.3 |",
                  "|---|---|---|---|"]
        for k, v in comparison["table_4_3_key"].items():
            lines.append(f"| {k} | {v:.4g} | {best.key[k]:.4g} "
                         f"({100 * comparison['optimum_relative_to_table_4_3'][k]:+.1f}%) | "
                         f"{ref['key_parameters'][k]:.4g} "
                         f"({100 * ref['relative_change'][k]:+.1f}%) |")
        lines.append(f"\nThe nearest optimum (CMA-ES from Table 4.3's key set, step 0.02 of the "
                     f"box) has cost {ref['cost']:.3g}.")
    if len(study) > 1:
        lines += ["", "Stiffness study (m_tot, l_tot and k_lin fixed, the rest re-optimised):", "",
                  "| k / k_opt | k_lin | in Table 4.1 | cost | reaches targets |",
                  "|---|---|---|---|---|"]
        for row in data["stiffness_study"]:
            lines.append(f"| {row['k_factor']:.1f} | {row['k_lin']:.4g} | "
                         f"{'no (box widened)' if row['outside_table_4_1'] else 'yes'} | "
                         f"{row['cost']:.3g} | {'yes' if row['reaches_targets'] else 'no'} |")
    (out / "design.md").write_text("\n".join(lines) + "\n")
    if len(study) > 1:
        _study_figure(study, best, R, out / "stiffness_study.png")

    body = 4 * best.key["m_tot"]          # the trunk mass is a quarter of the body (thesis)
    leg_l = best.key["l_tot"]
    leg_m = best.key["eta"] * best.key["m_tot"]
    M = np.logspace(-1.5, 3, 50)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    axes[0].loglog(M, leg_l * (M / body) ** ALLOMETRY["leg_length_exponent"], "k-",
                   label="length ~ M^0.4")
    axes[0].loglog([body], [leg_l], "go", label="designed leg")
    axes[0].set_xlabel("body mass [kg]")
    axes[0].set_ylabel("leg length [m]")
    axes[1].loglog(M, leg_m * (M / body) ** ALLOMETRY["leg_mass_exponent"], "k-",
                   label="leg mass ~ M^1.0")
    axes[1].loglog([body], [leg_m], "go", label="designed leg")
    axes[1].set_xlabel("body mass [kg]")
    axes[1].set_ylabel("leg mass [kg]")
    for a in axes:
        a.legend(fontsize=8)
    fig.suptitle("Fig. 4.6: " + ALLOMETRY["source"] + "; lines through the design (slopes only)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "allometry.png", dpi=110)
    plt.close(fig)
    return data


def _study_figure(study, best, R, path: Path) -> None:
    """Figs. 4.3-4.5 against k_lin; points outside Table 4.1's k_lin box drawn open."""
    import matplotlib.pyplot as plt

    ks = np.array([row["k_lin"] for row in study])
    res = [row["result"] for row in study]
    out_box = np.array([row["outside_table_4_1"] for row in study])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))

    def plot(ax, vals, mk, label):
        vals = np.asarray(vals)
        line, = ax.plot(ks, vals, "-", lw=1, label=label)
        c = line.get_color()
        ax.plot(ks[~out_box], vals[~out_box], mk, color=c)
        ax.plot(ks[out_box], vals[out_box], mk, mfc="none", color=c)

    for key, mk in zip(FREQ_KEYS, "osd^"):
        plot(axes[0], [r.achieved["frequencies_dimensionless"][key] for r in res], mk, key)
        if key != "swing_l":
            axes[0].axhline(best.targets[key], ls=":", color="0.5")
    axes[0].set_ylabel(f"frequency [sqrt(g/{R.length})]")
    axes[0].set_title("Fig. 4.3: frequencies reached (targets dotted)", fontsize=9)
    for ax, names, total, what, fig_no in (
            (axes[1], ("m_trunk", "m_thigh", "m_shank", "m_foot"), "m_tot", "mass", "4.4"),
            (axes[2], ("l_thigh", "l_shank", "l_foot"), "l_tot", "length", "4.5")):
        for name, mk in zip(names, "osd^"):
            plot(ax, [r.parameters[name] / r.key[total] for r in res], mk, name)
        ax.set_ylabel(f"{what} / {total}")
        ax.set_title(f"Fig. {fig_no}: {what} distribution", fontsize=9)
    lo, hi = BOUNDS["k_lin"]
    for ax in axes:
        ax.set_xlabel(f"k_lin [{R.stiffness_unit}]")
        if ks.max() > hi:
            ax.axvspan(hi, ks.max(), color="0.9", zorder=0)
        if ks.min() < lo:
            ax.axvspan(ks.min(), lo, color="0.9", zorder=0)
        ax.legend(fontsize=7)
    note = (f"units: {R.name}. Open markers, shaded: k_lin outside Table 4.1's [{lo:g}, {hi:g}]"
            f" (box widened for the study to [{study[0]['k_lin_box'][0]:.3g}, "
            f"{study[0]['k_lin_box'][1]:.3g}])" if out_box.any() else f"units: {R.name}")
    fig.suptitle(note, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def design_file_parameters(content: dict, units: str | None) -> tuple[dict, str, float]:
    """(parameters, units, g) from an --evaluate file: a flat parameter set or a design.json
    (its `parameters`, `units` and `g`). A file's stated units win over none given; a
    conflicting --units is refused."""
    from ..errors import ModelError

    if not isinstance(content, dict):
        raise ModelError("parameter file must hold a JSON object")
    params = content.get("parameters", content) if isinstance(content.get("parameters"),
                                                              dict) else content
    stated = content.get("units") if isinstance(content.get("units"), str) else None
    if stated is not None and stated not in READINGS:
        raise ModelError(f"file states units {stated!r}: one of {', '.join(READINGS)}")
    if stated and units and stated != units:
        raise ModelError(f"file states units {stated!r} but --units {units} was given")
    g = content.get("g", params.get("g", G_SI))
    if not isinstance(g, (int, float)) or g <= 0:
        raise ModelError(f"g must be a positive number, got {g!r}")
    return params, units or stated or DEFAULT_UNITS, float(g)


def evaluate_file(content: dict, units: str | None = None) -> dict:
    """Frequencies of a full parameter set (the PARAMETER_NAMES, optionally g and units), or of
    the `parameters` of a design.json, read in `units` (default: the file's, else thesis)."""
    from ..errors import ModelError
    from .pantograph import modal_residuals

    params, units, g = design_file_parameters(content, units)
    missing = [k for k in PARAMETER_NAMES if k not in params]
    if missing:
        raise ModelError(f"parameter file lacks {', '.join(missing)}")
    for k in PARAMETER_NAMES:
        v = params[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise ModelError(f"parameter {k} must be a positive number, got {v!r}")
    R = reading(units)
    A = analysis()
    par = {k: float(params[k]) for k in PARAMETER_NAMES}
    r = A.frequencies(par, g, R)
    return {"units": R.name, "unit_convention": R.describe(g),
            "frequencies_rad_s": r["frequencies_rad_s"],
            "frequencies_dimensionless": r["frequencies_dimensionless"],
            "frequency_unit": r["frequency_unit"],
            "damping_ratio_swing_alpha": r["damping_ratio_swing_alpha"],
            "joint_parameters": {"k_lin": r["joint_stiffness_N_m_per_rad"],
                                 "b_lin": r["joint_damping_N_m_s_per_rad"],
                                 "units": "N m/rad, N m s/rad (the model file's k_lin, b_lin)"},
            "modal_residuals": modal_residuals(par), "decoupling": A.decoupling(par, g), "g": g}
