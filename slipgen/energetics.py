"""Energetics of a stride: where the energy E = T + U_g + U_e(s) goes, per control and element.

Over one full stride (a half-stride 'swap' pattern and its mirror image) of the event-based
simulation,

    E_end - E_start = sum_switches W_c + sum_resets R - sum_touchdowns L_td - sum_dampers D_i
                      + sum_torques W_j

    W_c   = E(x, s+) - E(x, s-)       a thrust or liftoff switch of leg rest lengths at state x:
                                      the work of the control in that rest length (thrust work)
    L_td  = E(x-) - E(Delta(x-))      the kinetic energy lost in a touchdown impulse (3.11)
    R     = E(Delta(x-)) - E(x-)      any other reset (a massless leg's held flight length)
    D_i   = int b_i (ds_i/dt)^2 dt    damper i (Rayleigh D_i = b_i/2 ds_i^2, power 2 D_i)
    W_j   = int tau_j ds_j/dt dt      joint torque j (its work on the model)

E and the damper powers come from the model's declarations (the compiled energy function; the
power of each declared damper translated from its sympy expression); D_i is integrated by
Gauss-Legendre quadrature on the phase flows, its panels graded from a phase's start where a
fast mode decays there (panel_edges); the balance residual (E_end - E_start minus the terms)
measures the quadrature's error, and a solve whose ledger does not close is refused. Derived figures: mean power = net control work / stride time,
distance = forward displacement per stride, cost of transport = positive control work /
(m_tot g distance) (null for a gait in place).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .calls import NumericFunction
from .codegen import CompiledModel
from .hybrid import HybridPattern
from .modelinfo import info
from .simulate import Simulator, mirrored

GAUSS_NODES = 6          # Gauss-Legendre nodes per panel
PANEL = 0.1              # panel length, in units of the time scale sqrt(l_0 / g)
_SIMULATORS: dict = {}   # the ledger's event-based simulators, one per model, pattern and tol


def _simulators(cm: CompiledModel, pattern: HybridPattern, tol: float) -> list[Simulator]:
    """The ledger's simulators of a pattern (and of its mirror image for a half stride),
    made once per process: a new one per ledger built its phase flows and calibrated its
    step sizes again, most of a solve's ledger (5 of 10 ms on nc_hopper)."""
    key = (cm.key, cm.model.name, pattern.name, pattern.symmetry, tuple(pattern.event_names),
           tol)
    if key not in _SIMULATORS:
        sims = [Simulator(cm, pattern, tol)]
        if pattern.symmetry == "swap":
            sims.append(Simulator(cm, mirrored(pattern), tol))
        _SIMULATORS[key] = sims
    return _SIMULATORS[key]


def model_constants(model, p) -> tuple[float, float]:
    """(m_tot, g) at the parameter values: the sum of the declared masses and the gravity."""
    sc = model.scales(p)
    return sc["mass"], sc["gravity"]


def damper_powers(cm: CompiledModel) -> NumericFunction:
    """P(x, p) -> the power b_i (ds_i/dt)^2 dissipated by each declared damper, then the power
    tau_j ds_j/dt each joint torque puts in (compiled)."""
    return cm.numeric("damper_powers")


def switch_controls(model) -> dict[str, list[str]]:
    """Per leg, the controls in the rest values of the springs its thrust switch changes."""
    return info(model).switch_controls


def _energy(cm, x, p, s) -> float:
    return float(np.sum(cm.call("energy", x, p, s)))


def _gauss(n: int):
    t, w = np.polynomial.legendre.leggauss(n)
    return (t + 1) / 2, w / 2


def panel_edges(T: float, h_max: float, rho: float) -> np.ndarray:
    """Quadrature panels over [0, T]: at most h_max long, and graded from the start where the
    phase's fastest rate rho (spectral radius of df/dx at its start) exceeds 1 / h_max: a mode
    damped at rho after the mode switch (the pantograph's foot after liftoff, rho ~ 1250
    sqrt(g/l_0)) decays as e^(-rho t), resolved by panels 1/rho, 2/rho, 4/rho, ... up to h_max
    (6 Gauss nodes on a panel of rho h = 1 integrate it to ~1e-10; on h_max, rho h ~ 100,
    the ledger missed 40% of a phase's damper work)."""
    edges, t = [0.0], 0.0
    h = 1.0 / rho if rho * h_max > 1.0 else h_max
    while h < h_max and t + h < T:
        t += h
        edges.append(t)
        h *= 2.0
    n = max(1, math.ceil((T - t) / h_max))
    return np.concatenate([edges, t + (T - t) * np.arange(1, n + 1) / n])


def _damper_work(sim: Simulator, k: int, z0: np.ndarray, p, T: float, power, nx: int,
                 ts: float) -> np.ndarray:
    """int_0^T P_i(x(t)) dt on phase k's flow from z0, by Gauss-Legendre panels (panel_edges)."""
    edges = panel_edges(T, PANEL * ts, sim.fastest_rate(k, z0[:nx], p))
    tn, wn = _gauss(GAUSS_NODES)
    total = None
    z, t_now = np.array(z0, float), 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        h = b - a
        for tk, wk in zip(tn, wn):
            t_node = a + tk * h
            z, _ = sim.integrate(k, z, p, t_node - t_now)
            t_now = t_node
            val = wk * h * np.atleast_1d(power(z[:nx], p))
            total = val if total is None else total + val
    return total if total is not None else np.zeros(0)


def stride_energetics(cm: CompiledModel, pattern: HybridPattern, x0, p,
                      tol: float = 1e-12) -> dict:
    """The ledger of one full stride from apex state x0 (event-based, tolerance tol)."""
    m = cm.model
    p = np.asarray(p, float)
    legs = m.leg_names
    controls = switch_controls(m)
    sims = _simulators(cm, pattern, tol)
    power = damper_powers(cm)
    ix = m.q.index(m.forward) if m.forward is not None else None
    nx = m.nx
    m_tot, g = model_constants(m, p)
    L = p[m.param_names.index("l_0")] if "l_0" in m.param_names else 1.0
    ts = math.sqrt(L / max(g, 1e-12))
    x = np.asarray(x0, float)
    E_start = _energy(cm, x, p, [0.0] * len(legs))
    nd = len(m.dampers)
    dampers = np.zeros(nd + len(m.torques))
    control_work = {c: 0.0 for c in m.control_names}
    switches, impacts, resets = [], [], []
    W_pos = W_net = L_td = R_tot = 0.0
    t_total = 0.0
    for sim in sims:
        st = sim.stride(x, p)
        starts = [st.start] + [e.state_after for e in st.events[:-1]]
        t_prev = 0.0
        for k, (phase, ev, xs) in enumerate(zip(sim.pattern.phases, st.events, starts)):
            T = ev.time - t_prev
            t_prev = ev.time
            dampers += _damper_work(sim, k, np.append(xs, 0.0), p, T, power, nx, ts)
            _, s_now = phase.flags(legs)
            _, s_next = sim.pattern.phase_after(k).flags(legs)
            Eb = _energy(cm, ev.state, p, s_now)
            Em = _energy(cm, ev.state_after, p, s_now)
            Ea = _energy(cm, ev.state_after, p, s_next)
            t_ev = t_total + ev.time
            if phase.end.kind == "touchdown":
                L_td += Eb - Em
                impacts.append({"event": ev.name, "time": t_ev, "loss": Eb - Em})
            elif abs(Em - Eb) > 0:
                R_tot += Em - Eb
                resets.append({"event": ev.name, "time": t_ev, "energy": Em - Eb})
            W = Ea - Em
            if any(a != b for a, b in zip(s_now, s_next)):
                W_net += W
                W_pos += max(W, 0.0)
                switches.append({"event": ev.name, "time": t_ev, "work": W})
                changed = [leg for leg, a, b in zip(legs, s_now, s_next) if a != b]
                names = sorted({c for leg in changed for c in controls[leg]})
                key = ",".join(names) if names else "thrust"
                control_work[key] = control_work.get(key, 0.0) + W
        t_total += st.period
        x = st.end
    E_end = _energy(cm, x, p, [0.0] * len(legs))
    dampers, torque_work = dampers[:nd], dampers[nd:]
    D = float(np.sum(dampers))
    W_t = float(np.sum(torque_work))
    distance = float(x[ix] - np.asarray(x0, float)[ix]) if ix is not None else 0.0
    in_place = abs(distance) <= 1e-9 * L
    cot = None if in_place else W_pos / (m_tot * g * abs(distance))
    residual = (E_end - E_start) - (W_net + R_tot - L_td - D + W_t)
    return {
        "stride_time": t_total,
        "energy_start": E_start, "energy_end": E_end,
        "control_work": control_work,
        "positive_control_work": W_pos,
        "net_control_work": W_net,
        "switches": switches,
        "touchdown_loss": L_td, "touchdowns": impacts,
        "reset_energy": R_tot,
        "damper_dissipation": {d.name: float(v) for d, v in zip(m.dampers, dampers)},
        "dissipated": D,
        "torque_work": {t.name: float(v) for t, v in zip(m.torques, torque_work)},
        "mean_power": W_net / t_total,
        "distance": distance,
        "speed": distance / t_total,
        "m_tot": m_tot, "g": g,
        "cost_of_transport": cot,
        "balance_residual": residual,
    }


def orbit_energetics(cm: CompiledModel, pattern: HybridPattern, orbit, tol: float = 1e-12) -> dict:
    """stride_energetics at an orbit's apex state and parameters."""
    return stride_energetics(cm, pattern, orbit.apex_vector(cm.model),
                             orbit.param_vector(cm.model), tol)


def _mass_and_gravity(cm: CompiledModel, p):
    """(m_tot, g) as expressions of the parameter vector p (the compiled `constants`)."""
    c = cm.functions["constants"](p)
    return c[0], c[1]


def stride_expressions(prob) -> dict:
    """The ledger's figures (all but the per-damper split) as CasADi expressions of the
    shooting unknowns (w, pf) of a ShootingProblem: switch work E(x+, s+) - E(x+, s-) and
    touchdown losses at the graph's event states, dissipation by the ledger's balance."""
    
    G = prob.expressions()
    cm, m = prob.cm, prob.model
    p, legs = G["p"], prob.legs
    f = 2.0 if prob.pattern.symmetry == "swap" else 1.0   # a half stride and its mirror
    E = lambda x, s: ca.sum1(cm.functions["energy"](x, p, s))   # noqa: E731
    W_pos = W_net = L = R = 0
    for k, phase in enumerate(prob.pattern.phases):
        _, s_now = phase.flags(legs)
        _, s_next = prob.pattern.phase_after(k).flags(legs)
        xe, xr = G["ends"][k], G["afters"][k]
        jump = E(xr, s_now) - E(xe, s_now)
        if phase.end.kind == "touchdown":
            L = L - jump
        else:
            R = R + jump
        if s_now != s_next:
            W = E(xr, s_next) - E(xr, s_now)
            W_net = W_net + W
            W_pos = W_pos + ca.fmax(W, 0)
    zero = [0.0] * len(legs)
    dE = E(G["x_final"], zero) - E(G["x0"], zero)
    T = ca.sum1(G["w"][prob.i_T]) * f
    if m.forward is not None:
        ix = m.q.index(m.forward)
        dist = (G["x_final"][ix] - G["x0"][ix]) * f
    else:
        dist = ca.MX(0)
    m_tot, g = _mass_and_gravity(cm, p)
    W_pos, W_net, L, R = W_pos * f, W_net * f, L * f, R * f
    return {"positive_control_work": W_pos, "net_control_work": W_net, "touchdown_loss": L,
            "dissipated": W_net + R - L - dE * f, "mean_power": W_net / T, "distance": dist,
            "speed": dist / T, "stride_time": T,
            "cost_of_transport": W_pos / (m_tot * g * ca.fabs(dist))}


ORBIT_FIGURES = ("positive_control_work", "net_control_work", "touchdown_loss", "dissipated",
                 "mean_power", "distance", "speed", "stride_time", "cost_of_transport")
_SHOOTING: dict = {}


def shooting_energetics(prob, w, pf) -> dict:
    """stride_expressions evaluated at a shooting solution (one graph evaluation: cheap enough
    for every point of a branch); cost of transport null in place."""
    key = id(prob)
    entry = _SHOOTING.get(key)
    if entry is None or entry[0] is not prob:
        G = prob.expressions()
        ex = stride_expressions(prob)
        F = NumericFunction(ca.Function("energetics", [G["w"], G["pf"]],
                                        [ca.vertcat(*[ex[n] for n in ORBIT_FIGURES])]))
        entry = _SHOOTING[key] = (prob, F)
    vals = np.atleast_1d(entry[1](w, pf))
    out = {n: float(v) for n, v in zip(ORBIT_FIGURES, vals)}
    L = prob.scales["length"]
    if not abs(out["distance"]) > 1e-9 * L or not np.isfinite(out["cost_of_transport"]):
        out["cost_of_transport"] = None
    out["source"] = "shooting"
    return out


def format_energetics(e: dict) -> str:
    """Two lines for `solve`."""
    cw = " ".join(f"{k} {v:.6g}" for k, v in e["control_work"].items()) or "none"
    dd = " ".join(f"{k} {v:.6g}" for k, v in e["damper_dissipation"].items()) or "none"
    cot = "- (in place)" if e["cost_of_transport"] is None else f"{e['cost_of_transport']:.6g}"
    return (f"  energetics per stride: control work {cw}; touchdown loss "
            f"{e['touchdown_loss']:.6g}; dampers {dd}\n"
            f"  mean power {e['mean_power']:.6g}, distance {e['distance']:.6g}, cost of "
            f"transport {cot}; ledger residual {e['balance_residual']:.2g}")
