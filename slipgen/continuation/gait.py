"""continue_gait: a gait family of a compiled model in one quantity, and with `switch` every
branch leaving one of its branch points."""
from __future__ import annotations

import numpy as np

from ..errors import ModelError, SimulationError, SolveError
from ..orbit import Orbit
from .problem import Branch, ContinuationOptions
from .switching import SWITCHABLE, switch_parameter

MAX_PATTERN_CHANGES = 6        # pattern changes followed in one continue_gait


def continue_gait(cm, gait: str, parameter: str, start: float, end: float,
                  fixes: dict[str, float] | None = None, params: dict[str, float] | None = None,
                  seed: Orbit | None = None, switch: bool = False, progress: bool = False,
                  step: float | None = None, accuracy: float | None = None,
                  **opts) -> list[Branch]:
    """Continue a gait family from parameter = start to end; with `switch`, also every branch
    leaving a special point of it (one level). step / accuracy: the shooting mesh's step and
    the accuracy every point must meet against its event-based re-simulation."""
    from ..orbit import orbit_solver, solve_gait
    from . import Continuation

    model = cm.model
    fixes = dict(fixes or {})
    if parameter in fixes:
        raise ModelError(f"{parameter} is the quantity continued (from {start:g} to {end:g}); "
                         f"it cannot also be fixed")
    free = ()
    if parameter in model.param_names and parameter not in model.control_names:
        free = (parameter,)
    mesh = {"step": step, "accuracy": accuracy}
    solver = orbit_solver(cm, gait, free_params=free, **mesh) if free else \
        orbit_solver(cm, gait, **mesh)
    solver.forget()                # each run starts as a new solver would (default mesh)
    opt = ContinuationOptions(**{k: v for k, v in opts.items()
                                 if k in ContinuationOptions.__dataclass_fields__})
    seed_fixes = {**fixes, parameter: start}
    if free:
        over = {**(params or {}), parameter: start}
        orbit0 = solve_gait(cm, gait, seed_fixes, over, seed, free_params=free, **mesh)
    else:
        orbit0 = solve_gait(cm, gait, seed_fixes, params, seed, **mesh)
    p = orbit0.param_vector(model)
    cont = Continuation(solver, parameter, fixes, p, opt)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=opt.max_points, desc=f"{model.name} {gait}", unit="pt", leave=False,
                   file=__import__("sys").stderr)
        cont.on_point = lambda n: bar.update(1)
    main = cont.run(orbit0, start, end, label="main")
    main.provenance["family"] = gait
    branches = [main]
    # across pattern changes the family goes on in the adjacent pattern, to the same end
    piece, c = main, cont
    lo, hi = min(start, end), max(start, end)
    for _ in range(MAX_PATTERN_CHANGES):
        sp = next((s for s in piece.special_points if s["type"] == "pattern_change"), None)
        if sp is None or not piece.stop_reason.startswith("pattern change"):
            break
        try:
            piece = c.follow_pattern_change(sp, f"past pattern change at {parameter}="
                                            f"{sp['value']:.8g}", (lo, hi))
        except (SolveError, SimulationError, np.linalg.LinAlgError) as e:
            sp["switch_failed"] = str(e)
            break
        c = Continuation(orbit_solver(cm, sp["new"], free_params=free, **mesh) if free else
                         orbit_solver(cm, sp["new"], **mesh), parameter, fixes, p, opt)
        branches.append(piece)
    if switch:
        for sp in main.special_points:
            if sp["type"] not in SWITCHABLE or sp["type"] == "pattern_change" or \
                    not sp.get("reliable", True):
                continue
            label = f"from {sp['type']} at {parameter}={sp['value']:.6g}"
            try:
                found = cont.switch(sp, switch_parameter(model, parameter), label)
            except (SolveError, SimulationError, np.linalg.LinAlgError) as e:
                sp["switch_failed"] = str(e)
                continue
            for br in found:
                br.provenance["family"] = _family(cm, br, sp)
            branches.extend(found)
    if bar is not None:
        bar.close()
    return branches


def _family(cm, br: Branch, special: dict) -> str:
    """The family name the atlas would give a switched branch (atlas.classify_branch)."""
    from ..atlas import classify_branch, gait_name
    from ..orbit import orbit_solver

    try:
        solver = orbit_solver(cm, br.gait)
        return gait_name(cm.model, solver.pattern.name, classify_branch(cm, solver, br, special))
    except (SolveError, SimulationError, ValueError):
        return br.provenance.get("label", br.gait)
