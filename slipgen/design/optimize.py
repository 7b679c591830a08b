"""CMA-ES design of the pantograph leg against a SLIP's eigenfrequencies (thesis 4.4).

The eight key parameters are optimised in the box of Table 4.1, mapped to [0, 1]; the cost is
eq. (4.26) on dimensionless frequencies (unit sqrt(g/l_0), g = 9.81 m/s^2). A key set that
breaks a modal condition or a bound costs 1e4 (1 + its violation), so CMA-ES is steered into
the feasible set. Population 100 (thesis), seeded: the same seed gives the same design.

One cost evaluation is a pair of 2x2 generalised eigenproblems (~0.3 ms); a generation of 100
takes ~30 ms in one process, less than starting worker processes would cost, so candidates
are evaluated in-process.
"""
from __future__ import annotations

import numpy as np

from ..errors import ModelError
from .pantograph import BOUNDS, KEYS, DesignResult, analysis, cost, full_parameters, \
    modal_residuals, slip_targets


PENALTY = 1e4   # above any feasible cost (frequency errors of order 10 give costs ~1e2)


def _to_key(u: np.ndarray) -> dict[str, float]:
    u = np.clip(u, 0.0, 1.0)
    return {k: float(min(max(lo + ui * (hi - lo), lo), hi))
            for ui, (k, (lo, hi)) in zip(u, BOUNDS.items())}


def evaluate_key(key: dict, targets: dict) -> tuple[float, dict | None, dict | None]:
    try:
        par = full_parameters(key)
    except ModelError:
        return PENALTY * (1.0 + _violation(key)), None, None
    ach = analysis().frequencies(par)
    return cost(ach, targets), par, ach


def _violation(key: dict) -> float:
    """Graded distance from feasibility: relative k2 excess plus relative negative masses."""
    from .pantograph import segment_masses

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
           progress: bool = False) -> DesignResult:
    """Run CMA-ES; `fixed` pins key parameters (e.g. k_lin for the stiffness study)."""
    import cma

    targets = targets or slip_targets()
    fixed = dict(fixed or {})
    free = [k for k in KEYS if k not in fixed]
    lo = np.array([BOUNDS[k][0] for k in KEYS])
    hi = np.array([BOUNDS[k][1] for k in KEYS])

    def key_of(u_free):
        u = np.empty(len(KEYS))
        fi = iter(u_free)
        for i, k in enumerate(KEYS):
            u[i] = (fixed[k] - lo[i]) / (hi[i] - lo[i]) if k in fixed else next(fi)
        return _to_key(u)

    es = cma.CMAEvolutionStrategy(
        [0.5] * len(free), 0.25,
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
        F = [evaluate_key(key_of(x), targets)[0] for x in X]
        n_eval += len(X)
        es.tell(X, F)
        history.append(float(min(F)))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(cost=f"{es.result.fbest:.3g}")
    if bar is not None:
        bar.close()
    key = key_of(es.result.xbest)
    c, par, ach = evaluate_key(key, targets)
    if par is None:
        raise ModelError("CMA-ES found no design satisfying the modal conditions and bounds")
    return DesignResult(key, par, targets, ach, c, analysis().decoupling(par),
                        modal_residuals(par), history, seed, n_eval)
