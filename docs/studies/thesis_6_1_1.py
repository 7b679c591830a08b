"""Thesis question 6.1.1: is the low top speed of the non-conservative SLIP due to damping?

Maximises forward speed dx on nc_hopper's G2 (slipgen optimize) at bounded thrust
l_thrust <= L, with the damping at the model's defaults, with the leg damping b_l free, and
with b_l and the hip damping b_alpha free (boxes below), each the larger of the local maxima
from two starts; prints a table (Markdown) and writes
docs/figures/thesis_6_1_1.png. Run: python docs/studies/thesis_6_1_1.py
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from slipgen.codegen import compile_model
from slipgen.errors import SlipgenError
from slipgen.model import load_model
from slipgen.optimize import Constraint, optimize_gait
from slipgen.orbit import Orbit

THRUST = [0.25, 0.5, 0.75, 1.0, 1.5, 2.0]
CASES = {"damping at defaults (b_l = 1, b_alpha = 0.1)": ([], {}),
         "b_l free in [0.05, 2]": (["b_l"], {"b_l": (0.05, 2.0)}),
         "b_l, b_alpha free in [0.01, 2]": (["b_l", "b_alpha"], {"b_l": (0.01, 2.0),
                                                                 "b_alpha": (0.01, 2.0)})}


def active(r: dict) -> str:
    o = r["optimization"]
    out = [f"{n} bound" for n, b in o["bounds"].items() if b["active"]]
    out += [c["constraint"] for c in o["multipliers"]["user"] if c["active"]]
    kinds = sorted({a["condition"].split(" in phase")[0] for a in o["multipliers"]["path_active"]})
    return ", ".join(out + kinds)


def main(out_png: str = "docs/figures/thesis_6_1_1.png") -> dict:
    cm = compile_model(load_model("nc_hopper"))
    rows = {}
    for case, (free, bounds) in CASES.items():
        seed = None
        rows[case] = []
        for L in THRUST:
            # a non-convex program: two starts (the gait's seed, the previous optimum), the
            # larger of the two local maxima kept
            found, err = [], None
            for s in ([None, seed] if seed is not None else [None]):
                try:
                    found.append(optimize_gait(cm, "G2", "dx", "maximize", free, {}, bounds,
                                               [Constraint("l_thrust", "<=", L)], seed=s,
                                               floquet=True)[0])
                except SlipgenError as e:
                    err = e
            if not found:
                rows[case].append({"thrust": L, "error": str(err)})
                continue
            r = max(found, key=lambda d: d["apex"]["dx"])
            seed = Orbit.from_dict(r)
            o = r["optimization"]
            rows[case].append({"thrust": L, "dx": r["apex"]["dx"], "free": o["free"],
                               "l_thrust": r["controls"]["l_thrust"],
                               "active": active(r), "kkt": o["kkt_residual"],
                               "resim": r["resimulation_residual"], "stable": r["stable"],
                               "cot": r["energetics"]["cost_of_transport"]})
    print("| case | l_thrust <= | max dx | free damping | active | CoT | KKT | re-sim |")
    print("|---|---|---|---|---|---|---|---|")
    for case, rs in rows.items():
        for r in rs:
            if "error" in r:
                print(f"| {case} | {r['thrust']} | - | - | refused: {r['error'][:90]} | | | |")
                continue
            fr = " ".join(f"{k}={v:.3f}" for k, v in r["free"].items()) or "-"
            print(f"| {case} | {r['thrust']} | {r['dx']:.4f} | {fr} | {r['active']} | "
                  f"{r['cot']:.3f} | {r['kkt']:.1e} | {r['resim']:.1e} |")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for case, rs in rows.items():
        ok = [r for r in rs if "error" not in r]
        ax.plot([r["thrust"] for r in ok], [r["dx"] for r in ok], "o-", label=case)
    ax.set_xlabel("thrust bound  l_thrust <= L  [l_0]")
    ax.set_ylabel("largest apex speed dx  [sqrt(g l_0)]")
    ax.set_title("nc_hopper G2: top speed at bounded thrust (slipgen optimize)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    return rows


if __name__ == "__main__":
    rows = main(*sys.argv[1:])
    Path("/tmp/thesis_6_1_1.json").write_text(json.dumps(rows, indent=1))
