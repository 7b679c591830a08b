"""Pantograph leg design: modal conditions, eigenfrequencies and the task-space decoupling.

Key parameters (thesis 4.4.1, Table 4.1): total mass m_tot (leg + quarter trunk), leg-mass
ratio eta, total leg length l_tot, thigh-to-foot ratio gamma, rest-length ratio epsilon, pulley
ratio beta, stiffness k_lin and damping ratio b/k. The rest follows (4.15-4.18, MODELS.md):

    alpha = beta / (2 - beta);  k2 = alpha k_lin must lie in the k bounds [2, 10]
    l_0 = eps l_tot,  l2 = l_tot / 2,  l1 = gamma / (1 + gamma) l2,  l3 = l2 - l1
    m_leg = eta m_tot, m_trunk = m_tot - m_leg, and m1, m2, m3 from the linear system
        m1 + m2 + m3 = m_leg
        m3 l3 = m1 l1 + m2 (l1 - l3)                       (leg CoM on the hip-toe axis)
        I1 - I2 + I3 = (3 m1 + m2)/4 l1 (l1 + l3) - m2 l3^2 / 2,   I_i = rho_i^2 m_i l_i^2 / 4
    with rho = (2, 0.125, 1); b_lin = (b/k) k_lin.

Eigenfrequencies (thesis 4.4.2) at the rest configuration, from the model's M(q) and the
Hessian K of its elastic energy, joint block j = (q1, q2), body block b = (x, y):

    swing   lambda M_jj v = K_jj v
    stance  Phi = (d r_toe / d q_j)^-1 (d r_toe / d q_b)   (the pinned foot: dq_j = -Phi dq_b)
            M_st = M_bb - M_bj Phi - Phi^T M_bj^T + Phi^T M_jj Phi,  K_st = Phi^T K_jj Phi

omega = sqrt(lambda) in rad/s. Modes are named by their task-space direction (leg angle
versus leg length, d(alpha_leg, l) = J_task v), not by a fixed joint vector (MODELS.md). With
proportional damping D = (b/k) K the modal damping ratio is zeta_i = (b/k) omega_i / 2.
Dimensionless frequencies are omega / sqrt(g / l_0) (thesis Table 4.2's unit).

Units: k_lin is read as a torque stiffness in N m/rad and b_lin in N m s/rad (SI); the thesis's
tables print N/m and kg/s and g = 1 (MODELS.md: inconsistent). `evaluate` reports both the SI
values and the dimensionless ones with the unit named.
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np
import sympy as sp

from ..errors import ModelError
from ..mechanics import Mechanics
from ..model import load_model

RHO = (2.0, 0.125, 1.0)
G_SI = 9.81

# Table 4.1 bounds of the free key parameters
BOUNDS = {
    "m_tot": (0.4, 0.6), "eta": (0.1, 0.9), "l_tot": (0.2, 0.25), "gamma": (0.55, 0.93),
    "epsilon": (0.5, 0.9), "beta": (0.1, 1.9), "k_lin": (2.0, 10.0), "b_over_k": (0.001, 0.1),
}
KEYS = list(BOUNDS)
PARAMETER_NAMES = ["m_trunk", "m_thigh", "m_shank", "m_foot", "l_thigh", "l_shank", "l_foot",
                   "k_lin", "b_lin", "beta", "alpha", "l_0"]
FREQ_KEYS = ("swing_alpha", "swing_l", "stance_alpha", "stance_l")


def full_parameters(key: dict[str, float], check_bounds: bool = True) -> dict[str, float]:
    """The full pantograph parameter set from key parameters; raises ModelError with the reason
    for a set that breaks a modal condition or a bound."""
    missing = [k for k in KEYS if k not in key]
    if missing:
        raise ModelError(f"key parameters missing: {', '.join(missing)}")
    if check_bounds:
        for k, (lo, hi) in BOUNDS.items():
            if not lo * (1 - 1e-12) <= key[k] <= hi * (1 + 1e-12):
                raise ModelError(f"{k} = {key[k]:.6g} outside [{lo}, {hi}] (thesis Table 4.1)")
    beta = key["beta"]
    if not 0 < beta < 2:
        raise ModelError(f"beta = {beta} must lie in (0, 2)")
    alpha = beta / (2 - beta)
    k_lin = key["k_lin"]
    k_lo, k_hi = BOUNDS["k_lin"]
    if not k_lo * (1 - 1e-12) <= alpha * k_lin <= k_hi * (1 + 1e-12):
        raise ModelError(f"k2 = alpha k_lin = {alpha * k_lin:.4g} outside [{k_lo}, {k_hi}]")
    l_tot = key["l_tot"]
    l2, l1, l3 = segment_lengths(key)
    m_leg = key["eta"] * key["m_tot"]
    m1, m2, m3 = segment_masses(key)
    for name, v in (("m_thigh", m1), ("m_shank", m2), ("m_foot", m3)):
        if v <= 0:
            raise ModelError(f"modal conditions give a non-positive {name} = {v:.4g}")
    return {"m_trunk": key["m_tot"] - m_leg, "m_thigh": m1, "m_shank": m2, "m_foot": m3,
            "l_thigh": l1, "l_shank": l2, "l_foot": l3, "k_lin": k_lin,
            "b_lin": key["b_over_k"] * k_lin, "beta": beta, "alpha": alpha,
            "l_0": key["epsilon"] * l_tot}


def segment_lengths(key: dict) -> tuple[float, float, float]:
    """(l2, l1, l3) from (4.16): l2 = l_tot / 2, l1 = gamma / (1 + gamma) l2, l3 = l2 - l1."""
    l2 = key["l_tot"] / 2
    l1 = key["gamma"] / (1 + key["gamma"]) * l2
    return l2, l1, l2 - l1


def segment_masses(key: dict) -> tuple[float, float, float]:
    """(m1, m2, m3) from the mass sum, the CoM-on-axis and the inertia conditions."""
    l2, l1, l3 = segment_lengths(key)
    m_leg = key["eta"] * key["m_tot"]
    r1, r2, r3 = RHO
    # unknowns (m1, m2, m3): mass sum, CoM on the axis, inertia condition
    A = np.array([[1.0, 1.0, 1.0],
                  [l1, l1 - l3, -l3],
                  [r1 ** 2 * l1 ** 2 / 4 - 3 / 4 * l1 * (l1 + l3),
                   -r2 ** 2 * l2 ** 2 / 4 - 1 / 4 * l1 * (l1 + l3) + l3 ** 2 / 2,
                   r3 ** 2 * l3 ** 2 / 4]])
    m1, m2, m3 = np.linalg.solve(A, [m_leg, 0.0, 0.0])
    return float(m1), float(m2), float(m3)


def modal_residuals(par: dict[str, float]) -> dict[str, float]:
    """The four modal conditions evaluated on a full set (zero when they hold)."""
    l1, l2, l3 = par["l_thigh"], par["l_shank"], par["l_foot"]
    m1, m2, m3 = par["m_thigh"], par["m_shank"], par["m_foot"]
    I = [RHO[i] ** 2 * m * l ** 2 / 4 for i, (m, l) in enumerate(((m1, l1), (m2, l2), (m3, l3)))]
    return {"l2 = l1 + l3": l2 - (l1 + l3),
            "m3 l3 = m1 l1 + m2 (l1 - l3)": m3 * l3 - (m1 * l1 + m2 * (l1 - l3)),
            "inertia": (I[0] - I[1] + I[2]) - ((3 * m1 + m2) / 4 * l1 * (l1 + l3)
                                              - m2 * l3 ** 2 / 2),
            "alpha = beta/(2 - beta)": par["alpha"] - par["beta"] / (2 - par["beta"])}


class PantographAnalysis:
    """Numeric M, K, kinematics of the pantograph model file (lambdified once)."""

    def __init__(self, model_name: str = "pantograph"):
        self.model = load_model(model_name)
        me = Mechanics(self.model)
        self.me = me
        args = [list(me.q), me.p, me.thrust]
        self._M = sp.lambdify(args, me.M, "numpy")
        self._K = sp.lambdify(args, sp.hessian(me.elastic, list(me.q)), "numpy")
        leg = me.legs[0]
        task = sp.Matrix([leg.angle, leg.length])
        self._Jtask = sp.lambdify(args, task.jacobian(me.q), "numpy")
        self._Jtoe = sp.lambdify(args, leg.J, "numpy")
        rest = [s.rest for s in self.model.springs]
        self._rest = sp.lambdify([me.p, me.thrust], sp.Matrix(rest), "numpy")
        self.names = self.model.param_names

    def pvec(self, par: dict[str, float], g: float) -> np.ndarray:
        full = {**self.model.default_params(), **par, "g": g, "rho_thigh": RHO[0],
                "rho_shank": RHO[1], "rho_foot": RHO[2]}
        return np.array([full[n] for n in self.names], float)

    def rest_configuration(self, p) -> np.ndarray:
        with np.errstate(invalid="ignore"):   # the unused Piecewise branch may be NaN
            q1, q2 = np.ravel(self._rest(p, [0.0]))
        return np.array([0.0, 1.0, q1, q2])

    def task_inertia(self, q, p) -> np.ndarray:
        """Inertia in task coordinates (x, y, alpha_leg, l): J^-T M J^-1."""
        M = np.asarray(self._M(q, p, [0.0]), float)
        Jt = np.asarray(self._Jtask(q, p, [0.0]), float)
        J = np.vstack([np.eye(4)[:2], Jt])
        Ji = np.linalg.inv(J)
        return Ji.T @ M @ Ji

    def frequencies(self, par: dict[str, float], g: float = G_SI) -> dict:
        p = self.pvec(par, g)
        q = self.rest_configuration(p)
        M = np.asarray(self._M(q, p, [0.0]), float)
        K = np.asarray(self._K(q, p, [0.0]), float)
        Jt = np.asarray(self._Jtask(q, p, [0.0]), float)[:, 2:]
        b, j = slice(0, 2), slice(2, 4)
        import scipy.linalg as sl

        lam_sw, V_sw = sl.eigh(K[j, j], M[j, j])
        Jr = np.asarray(self._Jtoe(q, p, [0.0]), float)
        Phi = np.linalg.solve(Jr[:, j], Jr[:, b])
        Mst = M[b, b] - M[b, j] @ Phi - Phi.T @ M[b, j].T + Phi.T @ M[j, j] @ Phi
        Kst = Phi.T @ K[j, j] @ Phi
        lam_st, V_st = sl.eigh(Kst, Mst)
        l0 = par["l_0"]

        def angle_first(lam, V, task):
            # task-space direction of each mode: (d alpha_leg, d l / l_0)
            d = task @ V
            ang = np.abs(d[0]) / np.hypot(d[0], d[1] / l0)
            ia = int(np.argmax(ang))
            return np.sqrt(lam[ia]), np.sqrt(lam[1 - ia]), ang

        # stance modes: hip displacement dq_b maps to task-space (alpha, l) by -Jt Phi
        sw_a, sw_l, _ = angle_first(lam_sw, V_sw, Jt)
        st_a, st_l, _ = angle_first(lam_st, V_st, -Jt @ Phi)
        w = {"swing_alpha": sw_a, "swing_l": sw_l, "stance_alpha": st_a, "stance_l": st_l}
        unit = np.sqrt(g / l0)
        zeta = par["b_lin"] / par["k_lin"] * sw_a / 2
        return {"frequencies_rad_s": w,
                "frequencies_dimensionless": {k: v / unit for k, v in w.items()},
                "frequency_unit": f"sqrt(g / l_0) = {unit:.6g} rad/s (g = {g}, l_0 = {l0:.6g} m)",
                "damping_ratio_swing_alpha": zeta}

    def decoupling(self, par: dict[str, float], g: float = G_SI, n: int = 7) -> float:
        """Largest normalised off-diagonal task-space inertia |M_al| / sqrt(M_aa M_ll) over leg
        configurations around rest (0 for a perfectly decoupled leg)."""
        p = self.pvec(par, g)
        q0 = self.rest_configuration(p)
        worst = 0.0
        for dq1 in np.linspace(-0.3, 0.3, n):
            for dq2 in np.linspace(-0.3, 0.3, n):
                q = q0 + np.array([0, 0, dq1, dq2])
                Mx = self.task_inertia(q, p)
                worst = max(worst, abs(Mx[2, 3]) / np.sqrt(Mx[2, 2] * Mx[3, 3]))
        return worst


@lru_cache(maxsize=1)
def analysis() -> PantographAnalysis:
    return PantographAnalysis()


def slip_targets(model_name: str = "nc_hopper", params: dict | None = None) -> dict:
    """Target eigenfrequencies of the SLIP template (thesis Table 3.1), derived from its model:
    swing = joint block (alpha, l) with the body fixed, stance = body with the foot pinned."""
    m = load_model(model_name)
    me = Mechanics(m)
    p = np.array(m.param_vector(params), float)
    args = [list(me.q), me.p, me.thrust]
    pd = dict(zip(m.param_names, p))
    q = np.array([0.0, 1.0, pd.get("alpha_0", 0.0), pd.get("l_0", 1.0)])
    M = np.asarray(sp.lambdify(args, me.M, "numpy")(q, p, [0.0]), float)
    K = np.asarray(sp.lambdify(args, sp.hessian(me.elastic, list(me.q)), "numpy")(q, p, [0.0]),
                   float)
    J = np.asarray(sp.lambdify(args, me.legs[0].J, "numpy")(q, p, [0.0]), float)
    import scipy.linalg as sl

    b, j = slice(0, 2), slice(2, 4)
    lam_sw, V = sl.eigh(K[j, j], M[j, j])
    Phi = np.linalg.solve(J[:, j], J[:, b])
    Mst = M[b, b] - M[b, j] @ Phi - Phi.T @ M[b, j].T + Phi.T @ M[j, j] @ Phi
    lam_st, Vs = sl.eigh(Phi.T @ K[j, j] @ Phi, Mst)
    ia_sw = int(np.argmax(np.abs(V[0])))           # (alpha, l) joint coordinates
    ia_st = int(np.argmax(np.abs((-Phi @ Vs)[0])))
    D = np.asarray(sp.lambdify(args, sp.hessian(me.rayleigh, list(me.qd)), "numpy")(
        q, p, [0.0]), float)
    zeta = D[2, 2] / (2 * np.sqrt(K[2, 2] * M[2, 2]))
    return {"swing_alpha": float(np.sqrt(lam_sw[ia_sw])),
            "swing_l": float(np.sqrt(lam_sw[1 - ia_sw])),
            "stance_alpha": float(np.sqrt(lam_st[ia_st])),
            "stance_l": float(np.sqrt(lam_st[1 - ia_st])),
            "damping_ratio_swing_alpha": float(zeta)}


def cost(achieved: dict, targets: dict) -> float:
    """Thesis eq. (4.26)."""
    a = achieved["frequencies_dimensionless"]
    return ((targets["swing_alpha"] - a["swing_alpha"]) ** 2
            + 0.5 * (targets["stance_alpha"] - a["stance_alpha"]) ** 2
            + 0.5 * (targets["stance_l"] - a["stance_l"]) ** 2
            + 0.3 * (targets["damping_ratio_swing_alpha"]
                     - achieved["damping_ratio_swing_alpha"]) ** 2)


@dataclasses.dataclass
class DesignResult:
    key: dict
    parameters: dict
    targets: dict
    achieved: dict
    cost: float
    decoupling: float
    modal_residuals: dict
    history: list
    seed: int
    evaluations: int
