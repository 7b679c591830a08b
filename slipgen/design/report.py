"""Files and figures of `slipgen design pantograph` (thesis Tables 4.2/4.3, Figs. 4.3-4.6)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import write_json
from .pantograph import BOUNDS, FREQ_KEYS, PARAMETER_NAMES, analysis

# Kilbourne and Hoffman 2013 (PLoS One 8(11):e78392), as quoted by the thesis (4.6): leg length
# scales with body mass^0.4 and leg mass with body mass^1.0. The thesis gives no intercepts, so
# the lines are drawn through the designed leg (their slopes are the published result).
ALLOMETRY = {"leg_length_exponent": 0.4, "leg_mass_exponent": 1.0,
             "source": "Kilbourne & Hoffman 2013, PLoS One 8(11):e78392 (exponents via thesis 4.6)"}


def result_dict(r) -> dict:
    ach = r.achieved
    achieved = dict(ach["frequencies_dimensionless"])
    achieved["damping_ratio"] = ach["damping_ratio_swing_alpha"]
    targets = {k: r.targets[k] for k in FREQ_KEYS}
    targets["damping_ratio"] = r.targets["damping_ratio_swing_alpha"]
    return {"parameters": {k: float(r.parameters[k]) for k in PARAMETER_NAMES},
            "key_parameters": {k: float(v) for k, v in r.key.items()},
            "targets": targets, "achieved": achieved,
            "frequencies_rad_s": ach["frequencies_rad_s"], "frequency_unit": ach["frequency_unit"],
            "cost": r.cost, "decoupling": r.decoupling, "modal_residuals": r.modal_residuals,
            "seed": r.seed, "evaluations": r.evaluations,
            "units": "SI: kg, m, s; k_lin in N m/rad, b_lin in N m s/rad; g = 9.81 m/s^2"}


def stiffness_study(best, seed: int, generations: int, progress: bool = False):
    """Re-optimise with k_lin fixed at 80..120 % of the optimum (Figs. 4.3-4.5)."""
    from .optimize import design

    k0 = best.key["k_lin"]
    lo, hi = BOUNDS["k_lin"]
    rows = []
    for f in (0.8, 0.9, 1.0, 1.1, 1.2):
        k = float(np.clip(f * k0, lo, hi))
        r = best if f == 1.0 else design(best.targets, seed, fixed={"k_lin": k},
                                         max_generations=generations, progress=False)
        rows.append((f, k, r))
    return rows


def write_design(best, study, out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    data = result_dict(best)
    data["stiffness_study"] = [{"k_factor": f, "k_lin": k, **result_dict(r)} for f, k, r in study]
    data["allometry"] = ALLOMETRY
    write_json(out / "design.json", data)
    lines = ["| parameter | value | unit |", "|---|---|---|"]
    units = {"l_0": "m", "k_lin": "N m/rad", "b_lin": "N m s/rad", "beta": "1", "alpha": "1"}
    for k, v in data["parameters"].items():
        lines.append(f"| {k} | {v:.4f} | {units.get(k, 'kg' if k.startswith('m_') else 'm')} |")
    lines += ["", "| frequency | target | achieved | achieved rad/s |", "|---|---|---|---|"]
    for k in FREQ_KEYS:
        lines.append(f"| {k} | {data['targets'][k]:.4g} | {data['achieved'][k]:.4g} | "
                     f"{data['frequencies_rad_s'][k]:.4g} |")
    lines.append(f"| damping ratio (swing angle) | {data['targets']['damping_ratio']:.4g} | "
                 f"{data['achieved']['damping_ratio']:.4g} | |")
    lines.append(f"\nDimensionless unit: {data['frequency_unit']}. Cost (4.26): "
                 f"{best.cost:.4g}. Task-space decoupling |M_al|/sqrt(M_aa M_ll): "
                 f"{best.decoupling:.2e}.")
    (out / "design.md").write_text("\n".join(lines) + "\n")

    ks = [k for _, k, _ in study]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for key, mk in zip(FREQ_KEYS, "osd^"):
        axes[0].plot(ks, [r.achieved["frequencies_dimensionless"][key] for _, _, r in study],
                     mk + "-", label=key)
        if key != "swing_l":
            axes[0].axhline(best.targets[key], ls=":", color="0.5")
    axes[0].set_xlabel("k_lin [N m/rad]")
    axes[0].set_ylabel("frequency [sqrt(g/l_0)]")
    axes[0].set_title("Fig. 4.3: frequencies reached")
    axes[0].legend(fontsize=7)
    for ax, names, total, what, fig_no in (
            (axes[1], ("m_trunk", "m_thigh", "m_shank", "m_foot"), "m_tot", "mass", "4.4"),
            (axes[2], ("l_thigh", "l_shank", "l_foot"), "l_tot", "length", "4.5")):
        for name in names:
            ax.plot(ks, [r.parameters[name] / r.key[total] for _, _, r in study], "o-",
                    label=name)
        ax.set_xlabel("k_lin [N m/rad]")
        ax.set_ylabel(f"{what} / {total}")
        ax.set_title(f"Fig. {fig_no}: {what} distribution")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "stiffness_study.png", dpi=110)
    plt.close(fig)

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


def evaluate_file(params: dict) -> dict:
    """Frequencies of a given full parameter set (the PARAMETER_NAMES plus g)."""
    from ..errors import ModelError
    from .pantograph import modal_residuals

    missing = [k for k in PARAMETER_NAMES if k not in params]
    if missing:
        raise ModelError(f"parameter file lacks {', '.join(missing)}")
    for k in PARAMETER_NAMES:
        if not isinstance(params[k], (int, float)) or (k != "alpha_0" and params[k] <= 0):
            raise ModelError(f"parameter {k} must be a positive number, got {params[k]!r}")
    g = float(params.get("g", 9.81))
    A = analysis()
    par = {k: float(params[k]) for k in PARAMETER_NAMES}
    r = A.frequencies(par, g)
    return {"frequencies_rad_s": r["frequencies_rad_s"],
            "frequencies_dimensionless": r["frequencies_dimensionless"],
            "frequency_unit": r["frequency_unit"],
            "damping_ratio_swing_alpha": r["damping_ratio_swing_alpha"],
            "modal_residuals": modal_residuals(par), "decoupling": A.decoupling(par, g),
            "g": g, "units": "k_lin read as N m/rad, b_lin as N m s/rad (SI)"}
