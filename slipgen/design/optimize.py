"""CMA-ES design of the pantograph leg against a SLIP's eigenfrequencies (thesis 4.4).

The eight key parameters are optimised in the box of Table 4.1, mapped to [0, 1]; the cost is
eq. (4.26) on dimensionless frequencies in the unit of the chosen reading (`units`, default
the thesis's: k_lin in N/m at the length scale l_tot, frequencies in sqrt(g / l_tot)). A key
set that breaks a modal condition or a bound costs 1e4 (1 + its violation), so CMA-ES is
steered into the feasible set. Population 100 (thesis), seeded: the same seed gives the same
design. `fixed` pins key parameters, `bounds` widens or narrows the box for some of them (the
stiffness study fixes k_lin outside [2, 10] only with its bound widened, and says so);
`swing_ratio` evaluates the swing modes at the leg shortened to swing_ratio l_0 (section 6.1.2).

One cost evaluation is a pair of 2x2 generalised eigenproblems (~0.3 ms); a generation of 100
takes ~30 ms in one process, less than starting worker processes would cost, so candidates
are evaluated in-process.
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError
from .pantograph import BOUNDS, DEFAULT_UNITS, G_SI, KEYS, DesignResult, analysis, cost, \
    full_parameters, modal_residuals, reading, segment_masses, slip_targets


PENALTY = 1e4   # above any feasible cost (frequency errors of order 10 give costs ~1e2)


def evaluate_key(key: dict, targets: dict, units: str = DEFAULT_UNITS, swing_ratio: float = 1.0,
                 bounds: dict | None = None, g: float = G_SI):
    """(cost, full parameters, frequencies) of a key set; (penalty, None, None) if infeasible."""
    try:
        par = full_parameters(key, bounds=bounds)
    except ModelError:
        return PENALTY * (1.0 + _violation(key)), None, None
    ach = analysis().frequencies(par, g, units,
                                 None if swing_ratio == 1.0 else swing_ratio * par["l_0"])
    return cost(ach, targets), par, ach


def _violation(key: dict) -> float:
    """Graded distance from feasibility: relative k2 excess plus relative negative masses."""
    beta = key["beta"]
    alpha = beta / (2 - beta)
    k2 = alpha * key["k_lin"]
    lo, hi = BOUNDS["k_lin"]
    v = (max(0.0, lo - k2) + max(0.0, k2 - hi)) / (hi - lo)
    m = segment_masses(key)
    m_leg = key["eta"] * key["m_tot"]
    return v + sum(max(0.0, -mi) for mi in m) / m_leg


def design(targets: dict | None = None, seed: int = 1, popsize: int = 100,
           max_generations: int = 60, fixed: dict[str, float] | None = None,
           progress: bool = False, units: str = DEFAULT_UNITS, swing_ratio: float = 1.0,
           bounds: dict | None = None, x0: dict | None = None,
           sigma0: float = 0.25) -> DesignResult:
    """Run CMA-ES over the free key parameters in the box (Table 4.1 updated by `bounds`),
    from the box's centre or from the key set `x0`, step sigma0 in box-normalised units."""
    import cma

    R = reading(units)
    box = {**BOUNDS, **(bounds or {})}
    targets = targets or slip_targets()
    fixed = dict(fixed or {})
    for k, v in fixed.items():
        lo_k, hi_k = box[k]
        if not lo_k <= v <= hi_k:
            raise ModelError(f"fixed {k} = {v:.6g} outside its bounds [{lo_k}, {hi_k}]")
    free = [k for k in KEYS if k not in fixed]
    lo = np.array([box[k][0] for k in free])
    hi = np.array([box[k][1] for k in free])

    def key_of(u_free):
        u = np.clip(np.asarray(u_free, float), 0.0, 1.0)
        return {**fixed, **{k: float(min(max(l + ui * (h - l), l), h))
                            for k, ui, l, h in zip(free, u, lo, hi)}}

    u0 = [0.5] * len(free) if x0 is None else \
        [(x0[k] - l) / (h - l) for k, l, h in zip(free, lo, hi)]
    es = cma.CMAEvolutionStrategy(
        u0, sigma0,
        {"bounds": [0.0, 1.0], "popsize": popsize, "seed": seed, "verbose": -9,
         "maxiter": max_generations, "tolfun": 1e-12})
    history = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=max_generations, desc="CMA-ES", unit="gen", file=__import__("sys").stderr)
    n_eval = 0
    from ..deadline import check

    while not es.stop():
        check()
        X = es.ask()
        F = [evaluate_key(key_of(x), targets, R, swing_ratio, box)[0] for x in X]
        n_eval += len(X)
        es.tell(X, F)
        history.append(float(min(F)))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(cost=f"{es.result.fbest:.3g}")
    if bar is not None:
        bar.close()
    key = {k: key_of(es.result.xbest)[k] for k in KEYS}
    c, par, ach = evaluate_key(key, targets, R, swing_ratio, box)
    if par is None:
        raise ModelError("CMA-ES found no design satisfying the modal conditions and bounds")
    return DesignResult(key, par, targets, ach, c, analysis().decoupling(par),
                        modal_residuals(par), history, seed, n_eval, R.name, swing_ratio)
