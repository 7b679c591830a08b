"""Seeds without guessing: periodic orbits of a pattern found from apex states.

A search samples the apex section (a scrambled Sobol sequence, scipy.stats.qmc, over a box
around the rest posture), keeps the samples whose event-based stride completes the pattern, and
refines each on the stride map,

    minimise |P(z, u) - z|^2   over the free section states z and the controls u (fixes held)

(scipy.optimize.least_squares, trust-region reflective, finite-difference Jacobian of the
event-based stride). Each refined point is then solved as an ordinary orbit (multiple shooting,
exact Newton; orbit.OrbitSolver) on a mesh refined until it meets the solver's accuracy against
its event-based re-simulation (an orbit that cannot is refused, as by `solve`); distinct orbits
(apart by more than 1e-4 in the scaled section state) are listed with their residuals and
multipliers, and the refusals are counted by reason.

Box (in the model's length and velocity scales L, V, overridable by `ranges`): the vertical
coordinate in [1.05 L, 2 L] (in [0.8 L, L] for a section in stance); coordinates with a spring acting on them at its rest value +-0.2
(lengths in L, angles in rad), other coordinates +-0.2; velocities +-V (the forward rate in
[0, V]); controls in [0, 3 |default|] (or [0, 0.5] for a default of 0). A leg in stance at the
section is not sampled in its dependent states: they are solved from its foot constraints.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .errors import ModelError, SimulationError, SolveError


@dataclasses.dataclass
class Found:
    orbit: object
    start: dict            # the sample it came from
    refine_residual: float


def search_box(model, pattern_prob, p: np.ndarray, fixes: dict, ranges: dict | None = None):
    """(names, lower, upper) of the sampled unknowns: free section states and controls."""
    from .orbit import rest_values

    sc = model.scales(p)
    L, V = sc["length"], sc["velocity"]
    rest = rest_values(model, tuple(float(v) for v in p))
    names, lo, hi = [], [], []
    st = model.state_names
    fwd_rate = model.role("forward_rate")
    for a, i in enumerate(pattern_prob.free_section):
        n = st[i]
        if n in fixes or a not in pattern_prob.independent:  # a stance foot's states follow
            continue
        if i < model.nq:
            if model.q[i] == model.vertical:   # below the leg length with a foot on the ground
                a, b = (0.8 * L, 1.0 * L) if pattern_prob.stance0 else (1.05 * L, 2.0 * L)
            else:
                c = rest.get(i, 0.0)
                a, b = c - 0.2 * (L if i in rest else 1.0), c + 0.2 * (L if i in rest else 1.0)
        elif n == fwd_rate:
            a, b = 0.0, 1.0 * V
        else:
            a, b = -1.0 * V, 1.0 * V
        names.append(n)
        lo.append(a)
        hi.append(b)
    for c in model.control_names:
        if c in fixes:
            continue
        d = model.param(c).default
        names.append(c)
        lo.append(0.0)
        hi.append(3 * abs(d) if d else 0.5)
    for n, (a, b) in (ranges or {}).items():
        if n not in names:
            raise ModelError(f"--range {n}: not a searched unknown of this gait (searched: "
                             f"{', '.join(names)})")
        k = names.index(n)
        lo[k], hi[k] = float(a), float(b)
    return names, np.array(lo), np.array(hi)


def seed_search(cm, gait: str, fixes: dict, params: dict | None = None, samples: int = 64,
                ranges: dict | None = None, seed: int = 0, max_orbits: int = 10,
                progress=None) -> tuple[list[Found], dict]:
    """Periodic orbits of `gait` (a shipped gait or an event list) satisfying `fixes`, from
    `samples` apex states; returns the distinct orbits (by re-simulation residual) and stats."""
    from scipy.optimize import least_squares
    from scipy.stats import qmc

    from .orbit import apex_state, check_fix_count, coarsest_problem, orbit_solver

    model = cm.model
    solver = orbit_solver(cm, gait)
    p0 = np.array(model.param_vector({**(params or {})}), float)
    x_try = apex_state(model, {}, p0)

    prob0 = coarsest_problem(cm, solver.pattern)
    check_fix_count(prob0, gait, list(fixes))
    for k in fixes:
        if k not in prob0.z_names + prob0.free:
            raise ModelError(f"--fix {k}: not a section state or control of gait {gait} "
                             f"(choose from {', '.join(prob0.z_names + prob0.free)}; the "
                             "seed search does not fix the energy)")
    names, lo, hi = search_box(model, prob0, p0, fixes, ranges)
    st_names = model.state_names
    sim = solver.sim
    sc = model.scales(p0)
    zscale = np.array([sc["velocity"] if n.startswith("d") and n in st_names[model.nq:] else
                       sc["length"] for n in prob0.z_names])

    def unpack(v):
        given = dict(zip(names, v))
        given.update({k: val for k, val in fixes.items()})
        ctrl = {c: given.pop(c) for c in model.control_names if c in given}
        p = np.array(model.param_vector({**(params or {}), **ctrl}), float)
        apex = {k: val for k, val in given.items() if k in st_names}
        z = np.array([apex.get(n, x_try[st_names.index(n)]) for n in prob0.z_names])
        if prob0.stance0:          # feet in stance at the section: on the ground, at rest
            w = np.zeros(prob0.nw)
            w[prob0.i_u] = p[prob0.free_idx]
            z = prob0.complete(z, w, p)
        return np.array(prob0.start_state(z, p), float).ravel(), p

    # every independent section state, the vertical one too: the energy implies its periodicity
    # only near an orbit (elsewhere the same energy is met at another height)
    rows = [prob0.free_section[a] for a in prob0.independent]

    def residual(v):
        x0, p = unpack(v)
        try:
            end = prob0.apply_swap(sim.stride(x0, p).end)
        except (SimulationError, SolveError, ValueError):
            return np.full(len(rows), 10.0)
        r = (end - x0)[rows] / zscale[prob0.independent]
        return np.nan_to_num(r, nan=10.0, posinf=10.0, neginf=-10.0)

    sampler = qmc.Sobol(len(names), scramble=True, seed=seed) if names else None
    pts = qmc.scale(sampler.random(samples), lo, hi) if names else np.zeros((1, 0))
    found: list[Found] = []
    stats = {"samples": len(pts), "completed": 0, "refined": 0, "solved": 0, "names": names,
             "refused": {}}

    def refuse(e):
        why = _reason(str(e))
        n, first = stats["refused"].get(why, (0, str(e)))
        stats["refused"][why] = (n + 1, first)
    for k, v0 in enumerate(pts):
        if progress:
            progress(k, len(pts), len(found))
        if np.max(np.abs(residual(v0))) >= 10.0:
            continue
        stats["completed"] += 1
        try:
            ls = least_squares(residual, v0, bounds=(lo - (hi - lo), hi + (hi - lo)),
                               xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=60 * (len(v0) + 1))
        except (ValueError, np.linalg.LinAlgError):
            continue
        best = float(np.max(np.abs(ls.fun)))
        stats["best_refined"] = min(stats.get("best_refined", np.inf), best)
        if best > 1e-5:
            continue
        stats["refined"] += 1
        x0, p = unpack(ls.x)
        try:
            solver.refine = 1.0        # each orbit from the default mesh, refined to accuracy
            prob, w0 = solver.from_state(x0, p)
            orbit = solver.accurate(solver.solve(w0, prob, p, dict(fixes)), dict(fixes))
        except (SolveError, SimulationError) as e:
            refuse(e)
            continue
        stats["solved"] += 1
        z = np.array([orbit.apex[n] for n in prob0.z_names]) / zscale
        if any(np.max(np.abs(z - np.array([f.orbit.apex[n] for n in prob0.z_names]) / zscale))
               < 1e-4 for f in found):
            continue
        found.append(Found(orbit, dict(zip(names, map(float, v0))), float(np.max(np.abs(ls.fun)))))
        if len(found) >= max_orbits:
            break
    return found, stats


def _reason(message: str) -> str:
    """A refusal message with its numbers removed, so that like refusals count together."""
    import re

    head = message.split(":", 1)
    text = head[1] if len(head) > 1 and head[0].startswith("solve converged") else message
    text = re.sub(r"-?\d+\.\d*(e-?\d+)?|-?\d+e-?\d+", "#", text)
    return re.sub(r"\s+", " ", text).strip()
