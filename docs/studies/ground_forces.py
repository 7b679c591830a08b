"""Vertical ground reaction forces over a stride of extended_slip_biped: walking (double
support, no flight; the M shape of thesis Fig. 2.3) and running in place (RP, one hump per
stance). Writes docs/figures/ground_forces.png and prints the walking orbit.

    .venv/bin/python docs/studies/ground_forces.py
"""
from pathlib import Path

import numpy as np

from slipgen.codegen import compile_model
from slipgen.model import load_model
from slipgen.orbit import apex_state, orbit_solver, solve_gait
from slipgen.plot import plot_ground_forces
from slipgen.simulate import Simulator, mirrored, simulate_strides

WALK = "events:TD_L LO_R Apex swap"

cm = compile_model(load_model("extended_slip_biped"))
m = cm.model
p = np.array(m.param_vector(), float)
sv = orbit_solver(cm, WALK)
prob, w0 = sv.from_state(apex_state(m, {"y": 0.97, "dx": 0.3, "dalpha_L": 1.1}, p), p)
walk = sv.solve(w0, prob, p, {"dx": 0.3})
run = solve_gait(cm, "RP", {"y": 1.1})
panels = []
for title, orbit in (("walking, dx = 0.3 (apex in single stance)", walk),
                     ("running in place RP, y = 1.1", run)):
    pat = orbit_solver(cm, orbit.gait).pattern
    sims = [Simulator(cm, pat, max_step=0.005), Simulator(cm, mirrored(pat), max_step=0.005)]
    sts = simulate_strides(cm, pat, orbit.apex_vector(m), p, 2, max_step=0.005)
    panels.append((title, [(st, sims[k % 2]) for k, st in enumerate(sts)], p))
    print(title, {k: round(v, 7) for k, v in orbit.apex.items()},
          [(e["name"], round(e["time"], 7)) for e in orbit.events])
out = Path(__file__).resolve().parents[1] / "figures" / "ground_forces.png"
print(plot_ground_forces(cm, panels, out))
