"""Do gaits transfer? The pantograph's hopping in place against an nc_hopper matched to it.

The pantograph is Table 4.3's set (the model file's defaults) read in the chosen units (thesis:
the joint springs k_lin l_tot^2, b_lin l_tot^2 and g = 9.81 m/s^2; si: the defaults as they
are, with the printed g = 1). The match is physical, independent of the reading's frequency
unit: the hopper's rest length is the pantograph's l_0, so its dimensionless frequencies are
the pantograph's in rad/s over sqrt(g / l_0).

The nc_hopper's eigenfrequencies (dimensionless, l_0 = g = m_tot = 1) are
    swing angle sqrt(k_a / m_f), swing length sqrt(k_l / m_f),
    stance angle sqrt(k_a / m_b), stance length sqrt(k_l / m_b),
three degrees of freedom for four numbers (swing/stance ratios are both sqrt(m_b / m_f)). The
matched hopper takes the pantograph's swing angle, stance angle and stance length (the terms of
cost 4.26): m_f = 1 / (1 + (w_sw,a / w_st,a)^2), m_b = 1 - m_f, k_a = w_st,a^2 m_b,
k_l = w_st,l^2 m_b; the polar damping gives the pantograph's swing damping ratio and the radial
damping the same damping-to-stiffness ratio. Both HP families are continued in apex height and
compared in the hopper's units (y / l_0, l_thrust / l_0).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..codegen import compile_model
from ..continuation import continue_gait
from ..model import load_model
from .pantograph import DEFAULT_UNITS, G_SI, PARAMETER_NAMES, analysis, reading


def matched_nc_hopper(pant_params: dict[str, float], g: float,
                      units: str = DEFAULT_UNITS) -> dict[str, float]:
    """The nc_hopper parameters with the pantograph's frequencies at its own l_0 and g."""
    fr = analysis().frequencies(pant_params, g, units)
    unit = np.sqrt(g / pant_params["l_0"])
    w = {k: v / unit for k, v in fr["frequencies_rad_s"].items()}
    zeta = fr["damping_ratio_swing_alpha"]
    m_f = 1.0 / (1.0 + (w["swing_alpha"] / w["stance_alpha"]) ** 2)
    m_b = 1.0 - m_f
    k_a = w["stance_alpha"] ** 2 * m_b
    k_l = w["stance_l"] ** 2 * m_b
    b_over_k = pant_params["b_lin"] / pant_params["k_lin"] * np.sqrt(g / pant_params["l_0"])
    return {"m_b": m_b, "m_f": m_f, "k_alpha": k_a, "k_l": k_l,
            "b_alpha": 2 * zeta * np.sqrt(k_a * m_f), "b_l": b_over_k * k_l,
            "l_0": 1.0, "g": 1.0}


def compare_hopping(y_max: float = 3.0, points: int = 150, out: Path | None = None,
                    units: str = DEFAULT_UNITS) -> dict:
    R = reading(units)
    pm = load_model("pantograph")
    cm_p = compile_model(pm)
    pd = pm.default_params()
    table = {k: pd[k] for k in PARAMETER_NAMES}
    g = G_SI if R.joint_scaled else pd["g"]
    l0 = pd["l_0"]
    pant = {**R.model_parameters(table), "g": g}
    seed_y = pm.gaits["HP"]["seed"]["fix"]["y"]
    # the joint velocities in the shooting nodes dominate the arclength: larger steps
    bp = continue_gait(cm_p, "HP", "y", seed_y, y_max * l0, params=pant, max_points=points,
                       ds=0.1, ds_max=5.0)[0]
    nc_params = matched_nc_hopper(table, g, R)
    cm_n = compile_model(load_model("nc_hopper"))
    bn = continue_gait(cm_n, "HP", "y", seed_y / l0, y_max, params=nc_params,
                       max_points=points, ds=0.05, ds_max=0.2)[0]
    def max_multiplier(br):
        return [max((abs(complex(*m)) for m, t in zip(o.multipliers, o.multiplier_labels)
                     if not t), default=float("nan")) for o in br.points]

    m_tot = sum(table[k] for k in ("m_trunk", "m_thigh", "m_shank", "m_foot"))
    res = {"units": R.name, "unit_convention": R.describe(g),
           "toe_mass_ratio": analysis().toe_mass(table, g) / m_tot,
           "pantograph": {"params": {k: pant[k] for k in (*PARAMETER_NAMES, "g")},
                          "params_units": "model file units: k_lin N m/rad, b_lin N m s/rad",
                          "y": list(bp.values("y") / l0),
                          "l_thrust": list(bp.values("l_thrust") / l0),
                          "max_multiplier": max_multiplier(bp), "stop": bp.stop_reason},
           "matched_nc_hopper": {"params": nc_params, "y": list(bn.values("y")),
                                 "l_thrust": list(bn.values("l_thrust")),
                                 "max_multiplier": max_multiplier(bn),
                                 "stop": bn.stop_reason}}
    yp, lp = np.array(res["pantograph"]["y"]), np.array(res["pantograph"]["l_thrust"])
    yn, ln = np.array(res["matched_nc_hopper"]["y"]), np.array(res["matched_nc_hopper"]["l_thrust"])
    lo, hi = max(yp.min(), yn.min()), min(yp.max(), yn.max())
    if hi > lo:
        grid = np.linspace(lo, hi, 20)
        res["max_thrust_difference"] = float(np.max(np.abs(np.interp(grid, yp, lp) -
                                                            np.interp(grid, yn, ln))))
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        axes[0].plot(yp, lp, "o-", ms=3, label=f"pantograph (Table 4.3 set, {R.name} units)")
        axes[0].plot(yn, ln, "s-", ms=3, label="nc_hopper matched to its frequencies")
        axes[0].set_xlabel("apex height y / l_0")
        axes[0].set_ylabel("l_thrust / l_0")
        axes[0].legend(fontsize=8)
        for key, lab in (("pantograph", "pantograph"), ("matched_nc_hopper", "nc_hopper")):
            axes[1].plot(res[key]["y"], res[key]["max_multiplier"], ".-", label=lab)
        axes[1].axhline(1, color="k", lw=0.8)
        axes[1].set_xlabel("apex height y / l_0")
        axes[1].set_ylabel("max |non-trivial multiplier|")
        axes[1].legend(fontsize=8)
        fig.suptitle("hopping in place: does the SLIP gait transfer to the pantograph leg? "
                     f"(units: {R.name})",
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(out, dpi=110)
        plt.close(fig)
    return res
