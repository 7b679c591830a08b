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
    """A pattern's events with every multi-leg event split: `tokens`, and per new phase the old
    phase it comes from and whether it was inserted (zero duration at the old orbit)."""

    tokens: tuple[str, ...]
    source: tuple[int, ...]
    inserted: tuple[bool, ...]
    pattern: HybridPattern


def split_events(pattern: HybridPattern, orders: dict[int, tuple[str, ...]] | None = None,
                 symmetry: str | None = None) -> SplitPattern:
    """One event per leg for every event naming several legs, in `orders[k]` for event k
    (default: the event's own leg order), with the given symmetry (none, or 'swap')."""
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
            tokens.append(("=" if j > 0 else "") + f"{short}_{leg}")
            source.append(k)
            inserted.append(j > 0)
    untied = HybridPattern.from_events(pattern.model, pattern.name + "~untied", tokens, symmetry)
    return SplitPattern(tuple(tokens), tuple(source), tuple(inserted), untied)


def section_swap(prob: ShootingProblem) -> np.ndarray:
    """The model's symmetry S (a signed permutation) as a matrix on the untied problem's
    section coordinates."""
    sym = prob.model.leg_symmetry()
    idx = {s: a for a, s in enumerate(prob.free_section)}
    nz = len(prob.free_section)
    S = np.zeros((nz, nz))
    for a, s in enumerate(prob.free_section):
        S[a, idx[sym.perm[s]]] = sym.sign[s]
    return S


def symmetry_bases(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases of the symmetric (S q = q) and antisymmetric (S q = -q) subspaces."""
    vals, vecs = np.linalg.eigh(0.5 * (S + S.T))
    return vecs[:, vals > 0], vecs[:, vals < 0]


ZERO_PHASE = 1e-9      # a phase this short (relative to the stride) counts as zero: its two
                       # events may be swapped (Embedding.repeat / reorder)


def zero_phases(T, phases) -> list[int]:
    """Those of `phases` whose duration in T is zero (|T_k| <= ZERO_PHASE max(1, sum |T|))."""
    T = np.asarray(T, float)
    bound = ZERO_PHASE * max(1.0, float(np.sum(np.abs(T))))
    return [k for k in phases if abs(T[k]) <= bound]


@dataclasses.dataclass(frozen=True)
class NewPhase:
    """A phase of an embedding's pattern: from old phase `source` of repetition `copy` of the
    old stride; `inserted`: a split event's later leg (zero duration at the old orbit)."""

    source: int
    copy: int = 0
    inserted: bool = False
    reordered: bool = False     # a zero-duration phase whose two events come in the other
                                # order (its start: the new first event's reset)


class Embedding:
    """An orbit of one pattern written as an orbit of a related pattern, with the map of the
    shooting unknowns. Repetition c of the old stride is the old trajectory moved by

        C_c(x) = S^c x + c dx_fwd e_fwd      (S the model's symmetry for 'swap' patterns, else I)

    (dx_fwd the distance travelled per old stride); a split event's later legs start after the
    earlier legs' resets. Used for full-state analysis (untie) and branch switching (untie,
    repeat)."""

    def __init__(self, prob: ShootingProblem, tokens: list[str], symmetry: str | None,
                 phases: list[NewPhase], name: str):
        self.old = prob
        self.phases = phases
        m = prob.model
        pattern = HybridPattern.from_events(m, name, tokens, symmetry)
        segs = [1 if ph.inserted or ph.reordered else prob.disc.segments[ph.source]
                for ph in phases]
        steps = [1 if ph.inserted else prob.disc.steps[ph.source] for ph in phases]
        methods = [prob.disc.method if ph.inserted else prob.disc.phase_method(ph.source)
                   for ph in phases]
        first = [1.0 if ph.inserted else prob.disc.first[ph.source] for ph in phases] \
            if prob.disc.first else None
        disc = Discretisation(segs, steps, prob.disc.method,
                              methods if prob.disc.methods else None, first)
        free_params = tuple(f for f in prob.free if f not in prob.controls)
        self.prob = ShootingProblem(prob.cm, pattern, disc, free_params)

    # -- constructors ---------------------------------------------------------------------------
    @classmethod
    def untie(cls, prob: ShootingProblem, orders=None, symmetry: str | None = None):
        """A tied pattern untied: every multi-leg event split (symmetry none, or 'swap' for the
        family born where an antisymmetric multiplier passes -1)."""
        if prob.pattern.symmetry != "tied":
            raise ValueError("only tied patterns have an untied form")
        sp_ = split_events(prob.pattern, orders, symmetry)
        phases = [NewPhase(k, 0, ins) for k, ins in zip(sp_.source, sp_.inserted)]
        return cls(prob, list(sp_.tokens), symmetry, phases, sp_.pattern.name)

    @classmethod
    def repeat(cls, prob: ShootingProblem, reorder=frozenset()):
        """Two old strides as one: a 'swap' half stride and its mirror image (the full stride,
        no symmetry), or a stride twice (period doubling; a tied pattern stays tied). Each
        phase j in `reorder` (of the new pattern; one that may vanish, at zero duration here)
        has its two events swapped: 'TD_R =TD_L' becomes 'TD_L =TD_R', the family leaving with
        that foot first (the same orbit where the two resets commute)."""
        from .simulate import mirrored

        pat = prob.pattern
        second = mirrored(pat) if pat.symmetry == "swap" else pat
        tokens = [t for half in (pat, second) for t in half.spec[len("events:"):].split()
                  if t not in ("swap", "tied")]
        symmetry = None if pat.symmetry == "swap" else pat.symmetry
        phases = [NewPhase(k, c) for c in (0, 1) for k in range(prob.P)]
        _reorder(tokens, phases, reorder)
        name = pat.name + ("~full" if pat.symmetry == "swap" else "~doubled")
        return cls(prob, tokens, symmetry, phases, name)

    @classmethod
    def reorder(cls, prob: ShootingProblem, reorder):
        """The pattern itself with the events around each zero phase j in `reorder` swapped
        (as in repeat): a family crossing at a branch point with that foot first."""
        pat = prob.pattern
        tokens = [t for t in pat.spec[len("events:"):].split() if t not in ("swap", "tied")]
        phases = [NewPhase(k) for k in range(prob.P)]
        _reorder(tokens, phases, reorder)
        return cls(prob, tokens, pat.symmetry, phases, pat.name + "~reordered")

    # -- the map of unknowns --------------------------------------------------------------------
    def _copy(self, c: int, x: np.ndarray, shift: float) -> np.ndarray:
        if c == 0:
            return x
        m = self.old.model
        y = self.old.model.leg_symmetry().apply(x) if self.old.pattern.symmetry == "swap" \
            else x.copy()
        if m.forward is not None:
            y[m.q.index(m.forward)] += c * shift
        return y

    def unknowns(self, w, p_fixed) -> np.ndarray:
        """The new pattern's unknowns at the old orbit w."""
        t, u = self.old, self.prob
        w = np.asarray(w, float)
        p = t.full_params(w, p_fixed)
        x0 = t.start_state(w[t.i_z], p)
        ends = t.phase_end_states(w, p_fixed)
        x_end = t.reset(t.P - 1, ends[-1], p)
        m = t.model
        shift = float(x_end[m.q.index(m.forward)]) if m.forward is not None else 0.0
        nodes_t = w[t.i_nodes].reshape(t.S - 1, t.nx) if t.S > 1 else np.zeros((0, t.nx))
        first = np.cumsum([0] + list(t.disc.segments))      # first segment of each old phase
        T_old = w[t.i_T]
        swapped = [ph.source for ph in self.phases if ph.reordered]
        for k in sorted(set(swapped) - set(zero_phases(T_old, swapped))):
            raise SolveError(f"phase {k + 1} lasts {T_old[k]:.3g}: its events cannot be "
                             f"swapped (only a zero phase's)")
        out = np.zeros(u.nw)
        out[u.i_z] = x0[u.free_section]
        out[u.i_T] = [0.0 if ph.inserted or ph.reordered else w[t.i_T][ph.source]
                      for ph in self.phases]
        out[u.i_u] = w[t.i_u]
        nodes = []
        for j, ph in enumerate(self.phases):
            k, c = ph.source, ph.copy
            if not (ph.inserted or ph.reordered):
                for i in range(t.disc.segments[k] - 1):
                    nodes.append(self._copy(c, nodes_t[first[k] + i], shift))
                x = self._copy(c, ends[k], shift)      # the chain of a split event's resets
            if j == len(self.phases) - 1:
                break
            nxt = self.phases[j + 1]
            if nxt.inserted or nxt.reordered or ph.reordered:
                x = u.reset(j, x, p)               # the new order's chain of resets
                nodes.append(x)
            elif nxt.copy == c:
                nodes.append(self._copy(c, nodes_t[first[k + 1] - 1], shift))
            else:
                nodes.append(self._copy(c, x_end, shift))
        if nodes:
            out[u.i_nodes] = np.concatenate(nodes)
        return out

    def check(self, w_new, p_fixed) -> float:
        """Largest residual of the new internal and periodicity equations (0 at an orbit)."""
        G, Z = (np.asarray(a, float).ravel() for a in
                self.prob.stride_map_function(w_new, p_fixed)[:2])
        z = np.asarray(w_new)[self.prob.i_z]
        return float(max(np.max(np.abs(G), initial=0.0), np.max(np.abs(Z - z))))


def _reorder(tokens: list[str], phases: list[NewPhase], reorder) -> None:
    """Swap, in place, the two events around each zero phase j in `reorder`: 'E1 =E2' (phase
    j between them) becomes 'E2 =E1', phase j marked reordered."""
    for j in sorted(reorder):
        a, b = tokens[j - 1], tokens[j]
        if not (0 < j < len(tokens) - 1) or a.startswith("=") or not b.startswith("=") \
                or phases[j - 1].reordered:
            raise SolveError(f"phase {j + 1} of {' '.join(tokens)} cannot have its events "
                             f"swapped (not a zero phase between an event and its '=' partner, "
                             f"inside the stride)")
        tokens[j - 1], tokens[j] = b[1:], "=" + a
        phases[j] = dataclasses.replace(phases[j], reordered=True)


def Untied(prob: ShootingProblem) -> Embedding:
    """The untied problem of a tied gait (split events in the legs' order, no symmetry)."""
    return Embedding.untie(prob)


def commutator(M: np.ndarray, S: np.ndarray) -> float:
    """max |S M - M S| / max(1, max |M|): zero for a monodromy that commutes with S."""
    return float(np.max(np.abs(S @ M - M @ S))) / max(1.0, float(np.max(np.abs(M))))


def block_multipliers(M: np.ndarray, S: np.ndarray, energy_gradient=None, model=None,
                      zeros: tuple[int, int] = (0, 0)):
    """Multipliers of M split by the symmetry S: (mu, labels, symmetry tags), each block
    classified as floquet.classify does (the energy multiplier lies in the symmetric block);
    `zeros`: the structural zero multipliers of the symmetric block (the tied pattern's) and of
    the antisymmetric one (the untied pattern's less those)."""
    from .floquet import classify

    scale = max(1.0, float(np.max(np.abs(M))))
    comm = commutator(M, S)
    if comm > SYMMETRY_TOL:
        raise SolveError(f"full-state Floquet analysis: the monodromy does not commute with the "
                         f"leg swap (relative {comm:.2g}): the orbit is not symmetric")
    Qs, Qa = symmetry_bases(S)
    mus, labels, tags = [], [], []
    for Q, tag, g, nz in ((Qs, "symmetric", energy_gradient, zeros[0]),
                          (Qa, "antisymmetric", None, zeros[1])):
        if Q.shape[1] == 0:
            continue
        gb = None if g is None else Q.T @ g
        mu, lab, _ = classify(model, Q.T @ M @ Q, gb, scale=scale, zeros=nz)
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
            split = split_events(pattern, order, prob.pattern.symmetry)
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
            margin = min((float(np.asarray(sim.pattern.guard(
                sim.cm, i, st.events[i - 1].state_after, p)).ravel()[0]) for i in inserted),
                default=0.0)
            if best is None or margin > best[0]:
                best = (margin, st)
        if best is None:
            raise SolveError("untied stride: no order of the split events completes a stride ("
                             + "; ".join(errors) + ")")
        return best[1].end[self.prob.free_section]
