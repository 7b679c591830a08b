"""Thesis 6.1.2: can the spring stiffnesses be reduced when the leg may shorten during swing?

A swing-phase length control holds the swing leg at sigma l_0 (sigma <= 1) instead of l_0: the
swing modes are those of the joint block at that folded rest configuration (K_jj unchanged,
M_jj(q) at the shorter leg), the stance modes stay at l_0. For each sigma the least k_lin that
still reaches the targets (swing leg angle within 1 %, stance frequencies within 3 %) is found
by bisection on k_lin in Table 4.1's [2, 10]: at each trial k_lin, CMA-ES over the seven other
key parameters decides whether the targets are reached (so the answer is an upper bound on the
least stiffness, to the bisection's resolution and CMA-ES's reliability).
"""
from __future__ import annotations

from pathlib import Path

from ..io import write_json
from .pantograph import BOUNDS, DEFAULT_UNITS, KEYS, TOLERANCES, reading, reaches_targets, \
    target_errors

SWING_RATIOS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5)


def swing_length_study(targets: dict, seed: int = 1, popsize: int = 100, generations: int = 60,
                       ratios=SWING_RATIOS, units: str = DEFAULT_UNITS, steps: int = 6) -> dict:
    """For each swing length ratio sigma, the least k_lin reaching the targets (bisection)."""
    from .optimize import design

    lo, hi = BOUNDS["k_lin"]
    rows = []
    for sigma in ratios:
        trials = []

        def run(k):
            r = design(targets, seed, popsize, generations, fixed={"k_lin": k}, units=units,
                       swing_ratio=sigma)
            ok = reaches_targets(target_errors(r.achieved, r.targets))
            trials.append({"k_lin": k, "cost": r.cost, "reaches_targets": ok,
                           "relative_errors": target_errors(r.achieved, r.targets),
                           "key_parameters": r.key})
            return ok, r

        ok_hi, r_hi = run(hi)
        best = r_hi if ok_hi else None
        if ok_hi:
            a, b = lo, hi                     # invariant: b reaches, a is below the least k
            ok_lo, r_lo = run(lo)
            if ok_lo:
                b, best = lo, r_lo
            else:
                for _ in range(steps):
                    m = 0.5 * (a + b)
                    ok, r = run(m)
                    if ok:
                        b, best = m, r
                    else:
                        a = m
        trials.sort(key=lambda t: t["k_lin"])
        below = [t for t in trials if not t["reaches_targets"]]
        row = {"swing_ratio": sigma, "least_k_lin": b if ok_hi else None,
               "resolution": (b - a) if ok_hi else None, "trials": trials,
               # the targets missed just below the least stiffness
               "limiting_targets": [k for k, tol in TOLERANCES.items()
                                    if abs(below[-1]["relative_errors"][k]) > tol]
               if below else []}
        if best is not None:
            at_bound = [k for k in KEYS if k != "k_lin" and
                        min(abs(best.key[k] - BOUNDS[k][0]), abs(best.key[k] - BOUNDS[k][1]))
                        <= 1e-3 * (BOUNDS[k][1] - BOUNDS[k][0])]
            row |= {"key_parameters": best.key, "parameters_at_bounds": at_bound,
                    "achieved": dict(best.achieved["frequencies_dimensionless"],
                                     damping_ratio=best.achieved["damping_ratio_swing_alpha"]),
                    "joint_stiffness_N_m_per_rad": best.achieved["joint_stiffness_N_m_per_rad"]}
        rows.append(row)
    R = reading(units)
    return {"units": R.name, "unit_convention": R.describe(), "seed": seed, "popsize": popsize,
            "generations": generations, "rows": rows}


def write_swing_study(study: dict, out: Path) -> dict:
    """swing_study.json and swing_study.png; returns the json with a one-paragraph summary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    R = reading(study["units"])
    rows = study["rows"]
    base = rows[0]["least_k_lin"] if rows and rows[0]["swing_ratio"] == 1.0 else None
    parts = []
    for r in rows:
        k = r["least_k_lin"]
        parts.append(f"sigma {r['swing_ratio']:.1f}: " + (
            f"{k:.2f} {R.stiffness_unit}" + (f" ({100 * (k / base - 1):+.0f}%)" if base else "")
            if k is not None else "not reached at k_lin = 10"))
    study["summary"] = ("least k_lin reaching the targets with the swing leg at sigma l_0 "
                        "(bisection to " + (f"{rows[0]['resolution']:.2f}" if rows and
                                            rows[0]["resolution"] else "?")
                        + "): " + "; ".join(parts) + " (swing_study.png)")
    write_json(out / "swing_study.json", study)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    s = [r["swing_ratio"] for r in rows if r["least_k_lin"] is not None]
    k = [r["least_k_lin"] for r in rows if r["least_k_lin"] is not None]
    err = [r["resolution"] for r in rows if r["least_k_lin"] is not None]
    axes[0].errorbar(s, k, yerr=[err, [0] * len(err)], fmt="o-", capsize=3)
    axes[0].set_xlabel("swing leg length / l_0")
    axes[0].set_ylabel(f"least k_lin reaching the targets [{R.stiffness_unit}]")
    axes[0].set_ylim(BOUNDS["k_lin"][0] - 0.5, BOUNDS["k_lin"][1] + 0.5)
    axes[0].invert_xaxis()
    for r in rows:
        t = r["trials"]
        axes[1].semilogy([x["k_lin"] for x in t], [max(x["cost"], 1e-12) for x in t], ".-",
                         label=f"sigma = {r['swing_ratio']:.1f}")
    axes[1].set_xlabel(f"k_lin (fixed) [{R.stiffness_unit}]")
    axes[1].set_ylabel("best cost (4.26) by CMA-ES")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"thesis 6.1.2: a shorter swing leg against the stiffness needed "
                 f"(units: {R.name})", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "swing_study.png", dpi=110)
    plt.close(fig)
    return study
