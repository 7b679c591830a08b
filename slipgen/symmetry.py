"""Full-state analysis of symmetric gaits: the untied pattern of a tied gait, the leg-swap
symmetry on the section, and the full-state monodromy split into symmetric and antisymmetric
blocks.

A tied gait (legs in phase, L's states copied from R's) is solved in the reduced state. Its
stability against perturbations that break the symmetry needs the monodromy of the untied system
at the tied orbit. The untied pattern splits every event naming several legs (TD_RL) into one
event per leg (TD_R, TD_L), separated by a phase of zero duration at the tied orbit. Because the
two legs' events commute to first order (a massless leg touches down with its spring at rest, a
foot impulse changes only that foot's velocity, thrust and liftoff change forces additively),
the untied stride map is differentiable at the tied orbit and any order of the split events gives
its Jacobian.

The section state carries the swap S (legs R <-> L). P commutes with S at a symmetric orbit
(S z* = z*), so with orthonormal bases Q_s of ker(S - I) and Q_a of ker(S + I)

    M = [Q_s Q_a] diag(Q_s^T M Q_s, Q_a^T M Q_a) [Q_s Q_a]^T,

the multipliers of the symmetric block are those of the reduced (tied) monodromy and the
antisymmetric block holds the multipliers of perturbations that break the symmetry.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .errors import SolveError
from .floquet import SYMMETRY_TOL
from .hybrid import HybridPattern
from .shooting import Discretisation, ShootingProblem



@dataclasses.dataclass(frozen=True)
class SplitPattern:
    """A tied pattern's untied form: `pattern` and, per untied phase, the tied phase it comes
    from and whether it was inserted (zero duration at the tied orbit)."""

    pattern: HybridPattern
    source: tuple[int, ...]
    inserted: tuple[bool, ...]


def split_events(pattern: HybridPattern, orders: dict[int, tuple[str, ...]] | None = None
                 ) -> SplitPattern:
    """One event per leg for every event naming several legs, in `orders[k]` for event k
    (default: the event's own leg order); no symmetry."""
    tokens, source, inserted = [], [], []
    for k, ev in enumerate(pattern.events):
        legs = (orders or {}).get(k, ev.legs) if len(ev.legs) > 1 else ev.legs
        if sorted(legs) != sorted(ev.legs):
            raise ValueError(f"order {legs} is not a permutation of {ev.legs}")
        if ev.kind == "apex":
            tokens.append("Apex")
            source.append(k)
            inserted.append(False)
            continue
        short = ev.name.split("_")[0]
        for j, leg in enumerate(legs):
            tokens.append(f"{short}_{leg}")
            source.append(k)
            inserted.append(j > 0)
    untied = HybridPattern.from_events(pattern.model, pattern.name + "~untied", tokens, None)
    return SplitPattern(untied, tuple(source), tuple(inserted))


def section_swap(prob: ShootingProblem) -> np.ndarray:
    """The leg swap S as a matrix on the untied problem's section coordinates."""
    perm = prob.model.leg_swap()
    idx = {s: a for a, s in enumerate(prob.free_section)}
    nz = len(prob.free_section)
    S = np.zeros((nz, nz))
    for a, s in enumerate(prob.free_section):
        S[a, idx[perm[s]]] = 1.0
    return S


def symmetry_bases(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases of the symmetric (S q = q) and antisymmetric (S q = -q) subspaces."""
    vals, vecs = np.linalg.eigh(0.5 * (S + S.T))
    return vecs[:, vals > 0], vecs[:, vals < 0]


class Untied:
    """The untied shooting problem of a tied gait's problem, and the map of its unknowns."""

    def __init__(self, prob: ShootingProblem, split: SplitPattern | None = None):
        if prob.pattern.symmetry != "tied":
            raise ValueError("only tied patterns have an untied form")
        self.tied = prob
        self.split = split or split_events(prob.pattern)
        segs, steps = [], []
        for k, new in zip(self.split.source, self.split.inserted):
            segs.append(1 if new else prob.disc.segments[k])
            steps.append(1 if new else prob.disc.steps[k])
        disc = Discretisation(segs, steps, prob.disc.method)
        free_params = tuple(f for f in prob.free if f not in prob.controls)
        self.prob = ShootingProblem(prob.cm, self.split.pattern, disc, free_params)

    def unknowns(self, w, p_fixed) -> np.ndarray:
        """Untied unknowns at the tied orbit w: the full section state, zero durations for the
        inserted phases and, as their nodes, the states after the partial resets."""
        t, u = self.tied, self.prob
        w = np.asarray(w, float)
        p = t.full_params(w, p_fixed)
        x0 = t.start_state(w[t.i_z], p)
        ends = t.phase_end_states(w, p_fixed)
        nodes_t = w[t.i_nodes].reshape(t.S - 1, t.nx) if t.S > 1 else np.zeros((0, t.nx))
        out = np.zeros(u.nw)
        out[u.i_z] = x0[u.free_section]
        T_t = w[t.i_T]
        out[u.i_T] = [0.0 if new else T_t[k] for k, new in zip(self.split.source,
                                                                self.split.inserted)]
        out[u.i_u] = w[t.i_u]
        nodes, it = [], iter(nodes_t)
        phases = u.pattern.phases
        for j, (k, new) in enumerate(zip(self.split.source, self.split.inserted)):
            if new:
                continue
            for _ in range(t.disc.segments[k] - 1):      # inside tied phase k
                nodes.append(next(it))
            if k == t.P - 1:
                break
            # the group of split events ending tied phase k: phases j, j+1, ..., then a node
            x = ends[k]
            group = [i for i in range(j, len(phases)) if self.split.source[i] == k]
            for i in group[:-1]:
                x = u.reset(i, x, p)
                nodes.append(x)
            nodes.append(next(it))
        if nodes:
            out[u.i_nodes] = np.concatenate(nodes)
        return out

    def check(self, w_untied, p_fixed) -> float:
        """Largest residual of the untied internal and periodicity equations (0 at an orbit)."""
        G, Z, _, _ = (np.asarray(a, float).ravel() if a.ndim < 2 else a
                      for a in map(np.asarray, self.prob.stride_map_function(w_untied, p_fixed)))
        z = np.asarray(w_untied)[self.prob.i_z]
        return float(max(np.max(np.abs(G), initial=0.0), np.max(np.abs(Z.ravel() - z))))


def commutator(M: np.ndarray, S: np.ndarray) -> float:
    """max |S M - M S| / max(1, max |M|): zero for a monodromy that commutes with S."""
    return float(np.max(np.abs(S @ M - M @ S))) / max(1.0, float(np.max(np.abs(M))))


def block_multipliers(M: np.ndarray, S: np.ndarray, energy_gradient=None, model=None):
    """Multipliers of M split by the symmetry S: (mu, labels, symmetry tags), each block
    classified as floquet.classify does (the energy multiplier lies in the symmetric block)."""
    from .floquet import classify

    scale = max(1.0, float(np.max(np.abs(M))))
    comm = commutator(M, S)
    if comm > SYMMETRY_TOL:
        raise SolveError(f"full-state Floquet analysis: the monodromy does not commute with the "
                         f"leg swap (relative {comm:.2g}): the orbit is not symmetric")
    Qs, Qa = symmetry_bases(S)
    mus, labels, tags = [], [], []
    for Q, tag, g in ((Qs, "symmetric", energy_gradient), (Qa, "antisymmetric", None)):
        if Q.shape[1] == 0:
            continue
        gb = None if g is None else Q.T @ g
        mu, lab, _ = classify(model, None, Q.T @ M @ Q, gb, scale=scale)
        mus.append(mu)
        labels += lab
        tags += [tag] * len(lab)
    mu = np.concatenate(mus)
    order = np.argsort(-np.abs(mu), kind="stable")
    return mu[order], [labels[i] for i in order], [tags[i] for i in order]


def leg_orders(pattern: HybridPattern) -> list[dict[int, tuple[str, ...]]]:
    """Every ordering of the legs of the pattern's multi-leg events."""
    import itertools

    groups = [(k, ev.legs) for k, ev in enumerate(pattern.events) if len(ev.legs) > 1]
    choices = [list(itertools.permutations(legs)) for _, legs in groups]
    return [dict(zip([k for k, _ in groups], combo)) for combo in itertools.product(*choices)]


class UntiedStrideMap:
    """The event-based stride map of the untied system near a tied orbit: the legs' events of a
    tied group happen in whichever order the perturbed motion gives. Every order is simulated
    and the one kept whose inserted phases start with their guards most clearly positive (a
    wrong order starts an inserted phase with its guard already crossed)."""

    def __init__(self, cm, pattern: HybridPattern, prob: ShootingProblem, tol: float = 1e-12):
        from .simulate import Simulator

        self.prob = prob
        self.variants = []
        for order in leg_orders(pattern):
            split = split_events(pattern, order)
            inserted = [i for i, new in enumerate(split.inserted) if new]
            self.variants.append((Simulator(cm, split.pattern, tol=tol), inserted))

    def __call__(self, z, p) -> np.ndarray:
        from .errors import SimulationError

        x0 = self.prob.start_state(np.asarray(z, float), p)
        best, errors = None, []
        for sim, inserted in self.variants:
            try:
                st = sim.stride(x0, p)
            except SimulationError as e:
                errors.append(str(e))
                continue
            phases = sim.pattern.phases
            margin = min((float(np.asarray(sim.guard_expr(phases[i].end, phases[i],
                                                          st.events[i - 1].state_after,
                                                          p)).ravel()[0])
                          for i in inserted), default=0.0)
            if best is None or margin > best[0]:
                best = (margin, st)
        if best is None:
            raise SolveError("untied stride: no order of the split events completes a stride ("
                             + "; ".join(errors) + ")")
        return best[1].end[self.prob.free_section]
