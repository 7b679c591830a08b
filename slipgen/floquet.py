"""Monodromy and Floquet multipliers of the stride map P on the apex section.

P maps the section state z (all states but x, with dy = 0) to the section state at the next
apex (for 'swap' gaits: the half stride followed by the leg swap S). Controls are held fixed in
P, which gives non-conservative gaits isolated fixed points and a well-defined monodromy.

exact:  implicit differentiation of the shooting system. With G(z, v) = 0 the continuity and
        guard equations in the internal unknowns v (nodes, durations) and Z(z, v) the section
        state at the end,  dP/dz = Z_z - Z_v G_v^-1 G_z. The event-time sensitivities (the
        saltation terms) come from the guard rows of G; all Jacobians are exact.
fd:     central differences of the event-based stride map (thesis eq. 2.6),
        column i = (P(z + h e_i) - P(z - h e_i)) / (2 h).

Trivial multipliers, counted from the model's structure (never by size): +1 of the energy first
integral (derived conservative models), and the zeros forced by the stance phases' lower
dimension (trivial_zeros: a foot pinned at touchdown forgets its height and velocity).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .modelinfo import swing_kind
from .orbit import Orbit, OrbitSolver
from .simulate import Simulator

SYMMETRY_TOL = 1e-7      # relative commutator ||S M - M S|| / |M| of a symmetric monodromy


@dataclasses.dataclass
class FloquetResult:
    method: str
    monodromy: np.ndarray
    multipliers: np.ndarray
    labels: list[str]
    stable: bool | None                        # None: undetermined (see note)
    states: list[str]
    time: float
    symmetry: list[str] | None = None          # tied gaits: symmetric / antisymmetric
    full_stride: np.ndarray | None = None      # swap gaits: the full-stride multipliers mu^2
    note: str = ""                             # why part of the analysis is not given

    def to_dict(self) -> dict:
        d = {"method": self.method, "states": self.states,
             "monodromy": self.monodromy.tolist(),
             "multipliers": pairs(self.multipliers),
             "multiplier_labels": self.labels, "stable": self.stable, "time_s": self.time}
        if self.symmetry is not None:
            d["multiplier_symmetry"] = self.symmetry
        if self.full_stride is not None:
            d["full_stride_multipliers"] = pairs(self.full_stride)
        if self.note:
            d["floquet_note"] = self.note
        return d


def pairs(mu) -> list[list[float]]:
    return [[float(m.real), float(m.imag)] for m in mu]


def implicit_monodromy(prob, JG: np.ndarray, JZ: np.ndarray) -> np.ndarray:
    """dP/dz = Z_z - Z_v G_v^-1 G_z from the Jacobians (w.r.t. all unknowns) of the internal
    equations G and of the section end state Z."""
    iz, iv = prob.i_z, prob.i_internal
    return JZ[:, iz] - JZ[:, iv] @ np.linalg.solve(JG[:, iv], JG[:, iz])


def monodromy_exact(solver: OrbitSolver, orbit: Orbit) -> np.ndarray:
    prob = solver.problem_of(orbit)
    w = np.array(orbit.unknowns, float)
    p = orbit.param_vector(solver.model)
    _, _, JG, JZ = (np.array(a, float) for a in prob.stride_map_function(w, p))
    return on_chart(prob, w, p, implicit_monodromy(prob, JG, JZ))


def on_chart(prob, w, p, M: np.ndarray) -> np.ndarray:
    """The monodromy in the independent section states: M_i = (M B)_i with B = dz/dz_i the
    section's tangent space (stance legs at the section fix three states each); M itself
    when every section state is free."""
    if not prob.stance0:
        return M
    return (M @ prob.chart(w, p))[prob.independent]


def energy_gradient(solver: OrbitSolver, orbit: Orbit) -> np.ndarray | None:
    """d E(apex) / d z on the section (conservative models only)."""
    if not solver.model.conservative:
        return None
    prob = solver.problem_of(orbit)
    return prob.energy_gradient(np.array(orbit.unknowns, float), orbit.param_vector(solver.model))


def central_differences(P, z0: np.ndarray, step: float) -> np.ndarray:
    """Thesis eq. (2.6): column i = (P(z0 + h e_i) - P(z0 - h e_i)) / 2h (2n evaluations)."""
    cols = []
    for i in range(z0.size):
        e = np.zeros_like(z0)
        e[i] = step
        cols.append((P(z0 + e) - P(z0 - e)) / (2 * step))
    return np.column_stack(cols)


def monodromy_fd(solver: OrbitSolver, orbit: Orbit, step: float = 1e-5,
                 tol: float = 1e-12) -> np.ndarray:
    prob = solver.problem_of(orbit)
    p = orbit.param_vector(solver.model)
    sim = Simulator(solver.cm, solver.pattern, tol=tol)
    sim.set_schedule(np.diff([0.0] + [e["time"] for e in orbit.events]))
    w = np.array(orbit.unknowns, float)
    z0 = w[prob.i_z]

    def P(zi):
        z = z0.copy()
        z[prob.independent] = zi
        z = prob.complete(z, w, p)         # stance legs at the section: feet on the ground
        st = sim.stride(prob.start_state(z, p), p)
        return prob.apply_swap(st.end)[prob.free_section][prob.independent]

    return central_differences(P, z0[prob.independent], step)


def trivial_zeros(prob) -> int:
    """The number of zero multipliers the pattern's structure forces (counted once per
    shooting problem: ShootingProblem.trivial_zeros, every point of a branch asks)."""
    return prob.trivial_zeros


def count_trivial_zeros(prob) -> int:
    """The zero multipliers counted from the model's legs and the pattern's stance phases
    (Model.reset_deficiency), never read from their size."""
    pat = prob.pattern
    m = prob.model
    n = m.reset_deficiency([ph.contact for ph in pat.phases], pat.symmetry)
    # a massless leg in stance at the section has no swing rate on the section to forget
    # (its rates are dependent states): walking's half stride has one zero, not two
    held = {l.name for l in m.legs if l.name in pat.section_contact and l.massless
            and swing_kind(l) == "spring"}
    if pat.symmetry == "tied":           # a pair exchanged by the symmetry counts once
        sym = m.leg_symmetry()
        held = {min(n_, sym.leg(n_)) for n_ in held}
    n -= len(held)
    return min(max(n, 0), len(prob.free_section))


def classify(model, Mono: np.ndarray, energy_gradient: np.ndarray | None = None,
             scale: float | None = None, zeros: int = 0) -> tuple[np.ndarray, list[str], bool]:
    """Multipliers sorted by modulus, their labels, and stability.

    Trivial multipliers come from structure: `zeros` (trivial_zeros: the resets' rank
    deficiency) smallest-modulus ones are labelled 'trivial: reset'; for a conservative model
    (Model.conservative, derived from its elements) E(P(z)) = E(z), so grad E is a left
    eigenvector of M with multiplier 1 and ker(grad E^T) is invariant: the other multipliers
    are those of M restricted there (Q^T M Q, Q an orthonormal basis of the kernel: the
Householder reflection of g's direction, its other columns) and the
    energy multiplier is trace(M) - their sum (1 up to the integration error). The forward
    translation is not on the section. `scale` is kept for callers' signatures.
    """
    eg = None if energy_gradient is None else np.asarray(energy_gradient, float)
    if model.conservative and eg is not None and eg.any():
        g = eg / math.sqrt(eg @ eg)
        # Q: the Householder reflection taking g to -+e_1, its other columns (ker g^T)
        v = g.copy()
        v[0] += 1.0 if g[0] >= 0 else -1.0
        Q = (np.eye(g.size) - np.outer(v, (2.0 / float(v @ v)) * v))[:, 1:]
        red = np.linalg.eigvals(Q.T @ Mono @ Q)
        mu_e = Mono.trace() - red.sum()
        mu = np.append(red, mu_e)
        labels = ["" for _ in red] + ["trivial: energy"]
    else:
        mu = np.linalg.eigvals(Mono)
        labels = [""] * mu.size
    free = [i for i, l in enumerate(labels) if not l]
    for i in sorted(free, key=lambda i: abs(mu[i]))[:max(0, zeros)]:
        labels[i] = "trivial: reset"
    order = np.argsort(-np.abs(mu), kind="stable")
    mu = mu[order]
    labels = [labels[i] for i in order]
    nontrivial = [abs(m) for m, l in zip(mu, labels) if not l]
    stable = bool(max(nontrivial, default=0.0) < 1.0)
    return mu, labels, stable


def floquet(solver: OrbitSolver, orbit: Orbit, method: str = "exact",
            step: float = 1e-5) -> FloquetResult:
    """Multipliers in the full state: a tied gait's from the untied system at the orbit, split
    into symmetric and antisymmetric ones (symmetry.py); a swap gait's half-stride multipliers
    with their squares, the full-stride ones."""
    import time

    if method not in ("exact", "fd"):
        raise ValueError(f"unknown method {method!r} (exact or fd)")
    t0 = time.perf_counter()
    prob = solver.problem_of(orbit)
    if prob.pattern.symmetry == "tied":
        return _floquet_tied(solver, orbit, prob, method, step, t0)
    if method == "exact":
        Mono = monodromy_exact(solver, orbit)
    else:
        Mono = monodromy_fd(solver, orbit, step)
    dt = time.perf_counter() - t0
    mu, labels, stable = classify(solver.model, Mono, energy_gradient(solver, orbit),
                                  zeros=trivial_zeros(prob))
    full = mu ** 2 if prob.pattern.symmetry == "swap" else None
    return FloquetResult(method, Mono, mu, labels, stable, prob.chart_names, dt,
                         full_stride=full)


def _floquet_tied(solver, orbit, prob, method, step, t0) -> FloquetResult:
    """Full-state analysis of a tied orbit. Where the legs' split events do not commute to first
    order (the untied stride map has a kink at the orbit: its one-sided Jacobians M_R and
    S M_R S differ), antisymmetric multipliers do not exist; the symmetric (reduced) ones are
    reported, stability only where they already decide it (unstable), with the reason."""
    from .symmetry import (UntiedStrideMap, block_multipliers, commutator, section_swap)

    U = solver.untied(prob)
    p = orbit.param_vector(solver.model)
    w = U.unknowns(orbit.unknowns, p)
    _, _, JG, JZ = (np.array(a, float) for a in U.prob.stride_map_function(w, p))
    M_full = implicit_monodromy(U.prob, JG, JZ)
    S = section_swap(U.prob)
    kink = commutator(M_full, S)
    if kink > SYMMETRY_TOL:
        Mono = monodromy_exact(solver, orbit) if method == "exact" else \
            monodromy_fd(solver, orbit, step)
        dt = time_since(t0)
        mu, labels, stable = classify(solver.model, Mono, energy_gradient(solver, orbit),
                                      zeros=trivial_zeros(prob))
        note = (f"untied stride map not differentiable at this orbit (the legs' split events "
                f"do not commute: one-sided Jacobians differ by {kink:.2g} relative); "
                f"antisymmetric multipliers undefined, symmetric ones shown")
        return FloquetResult(method, Mono, mu, labels, False if not stable else None,
                             prob.z_names, dt, symmetry=["symmetric"] * len(labels),
                             note=note)
    if method == "exact":
        Mono = M_full
    else:
        P = UntiedStrideMap(solver.cm, prob.pattern, U.prob)
        Mono = central_differences(lambda z: P(z, p), w[U.prob.i_z], step)
    dt = time_since(t0)
    g = U.prob.energy_gradient(w, p) if solver.model.conservative else None
    zs = trivial_zeros(prob)
    mu, labels, tags = block_multipliers(Mono, S, g, solver.model,
                                         zeros=(zs, trivial_zeros(U.prob) - zs))
    nontrivial = [abs(m) for m, l in zip(mu, labels) if not l]
    stable = bool(max(nontrivial, default=0.0) < 1.0)
    return FloquetResult(method, Mono, mu, labels, stable, U.prob.z_names, dt, symmetry=tags)


def time_since(t0: float) -> float:
    import time

    return time.perf_counter() - t0


def attach(orbit: Orbit, fl: FloquetResult) -> Orbit:
    orbit.multipliers = pairs(fl.multipliers)
    orbit.multiplier_labels = fl.labels
    orbit.multiplier_symmetry = fl.symmetry
    orbit.full_stride_multipliers = None if fl.full_stride is None else pairs(fl.full_stride)
    orbit.stable = fl.stable
    orbit.floquet_note = fl.note or None
    return orbit


def stability_lines(multipliers, labels, symmetry=None, stable=None, note="",
                    full_stride=None) -> list[str]:
    """Text lines: the multipliers (antisymmetric ones marked), the full-stride ones of a swap
    gait, and the stability verdict (or why there is none)."""
    from .io import format_multipliers

    tags = symmetry or [""] * len(labels)
    marked = [", ".join(x for x in (lab, "antisymmetric" if tag == "antisymmetric" else "") if x)
              for lab, tag in zip(labels, tags)]
    lines = ["multipliers: " + format_multipliers(multipliers, marked)]
    if full_stride is not None:
        lines.append("full-stride multipliers: " + format_multipliers(full_stride, labels))
    if stable is None:
        lines.append("stability undetermined: " + (note or "no multipliers"))
    else:
        lines.append("stable" if stable else "unstable")
        if note:
            lines.append("note: " + note)
    return lines
