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
versus leg length, d(alpha_leg, l) = J_task v), not by a fixed joint vector (MODELS.md). The
modal damping ratio is zeta_i = v_i^T D v_i / (2 omega_i v_i^T M v_i) with D the Hessian of the
model's Rayleigh function (= (b/k) omega_i / 2 for its proportional dampers).

Units (a `Reading` of Table 4.3's k and b; the model file's springs are torsional, N m/rad):

    thesis  k_lin in N/m and b_lin in kg/s at the leg's length scale l_tot = l1 + l2 + l3:
            k_rot = k_lin l_tot^2, b_rot = b_lin l_tot^2; frequencies in sqrt(g / l_tot),
            g = 9.81 m/s^2. Table 4.3's set then gives Table 4.2 (swing angle 3.144 vs 3.16).
    si      k_lin in N m/rad and b_lin in N m s/rad as the model's own; frequencies in
            sqrt(g / l_0), g = 9.81 m/s^2 (Table 4.3's set gives swing angle 12.6).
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


@dataclasses.dataclass(frozen=True)
class Reading:
    """A reading of the design's k_lin, b_lin: the model's torsional k = k_lin s^2 and
    b = b_lin s^2 with s the length scale (1 when read as torsional already); frequencies in
    units of sqrt(g / L), L the reading's length scale."""
    name: str
    length: str                 # "l_tot" or "l_0"
    joint_scaled: bool          # k_lin, b_lin are linear (N/m, kg/s) at the length scale
    stiffness_unit: str
    damping_unit: str

    def length_scale(self, par: dict) -> float:
        if self.length == "l_tot":
            return par["l_thigh"] + par["l_shank"] + par["l_foot"]
        return par["l_0"]

    def model_parameters(self, par: dict) -> dict:
        """The parameters in the model file's units (k_lin in N m/rad, b_lin in N m s/rad)."""
        s2 = self.length_scale(par) ** 2 if self.joint_scaled else 1.0
        return dict(par, k_lin=par["k_lin"] * s2, b_lin=par["b_lin"] * s2)

    def describe(self, g: float = None) -> str:
        g = G_SI if g is None else g
        joint = (f"k_rot = k_lin {self.length}^2, b_rot = b_lin {self.length}^2 on the joints"
                 if self.joint_scaled else "k_lin, b_lin act on the joints as they are")
        return (f"{self.name}: k_lin in {self.stiffness_unit}, b_lin in {self.damping_unit} "
                f"({joint}); frequencies in sqrt(g / {self.length}), g = {g} m/s^2; "
                f"masses kg, lengths m")


READINGS = {"thesis": Reading("thesis", "l_tot", True, "N/m", "kg/s"),
            "si": Reading("si", "l_0", False, "N m/rad", "N m s/rad")}
DEFAULT_UNITS = "thesis"


def reading(units: str | Reading) -> Reading:
    if isinstance(units, Reading):
        return units
    if units not in READINGS:
        raise ModelError(f"unknown units {units!r}: one of {', '.join(READINGS)}")
    return READINGS[units]


def full_parameters(key: dict[str, float], check_bounds: bool = True,
                    bounds: dict | None = None) -> dict[str, float]:
    """The full pantograph parameter set from key parameters; raises ModelError with the reason
    for a set that breaks a modal condition or a bound (Table 4.1, updated by `bounds`; k2 must
    lie within k_lin's bounds, thesis 4.4.1)."""
    missing = [k for k in KEYS if k not in key]
    if missing:
        raise ModelError(f"key parameters missing: {', '.join(missing)}")
    box = {**BOUNDS, **(bounds or {})}
    if check_bounds:
        for k, (lo, hi) in box.items():
            if not lo * (1 - 1e-12) <= key[k] <= hi * (1 + 1e-12):
                where = "thesis Table 4.1" if box[k] == BOUNDS[k] else "the widened box"
                raise ModelError(f"{k} = {key[k]:.6g} outside [{lo}, {hi}] ({where})")
    beta = key["beta"]
    if not 0 < beta < 2:
        raise ModelError(f"beta = {beta} must lie in (0, 2)")
    alpha = beta / (2 - beta)
    k_lin = key["k_lin"]
    k_lo, k_hi = box["k_lin"]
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


def key_from_parameters(par: dict[str, float]) -> dict[str, float]:
    """The key parameters of a full set (the inverse of full_parameters where it holds)."""
    m_leg = par["m_thigh"] + par["m_shank"] + par["m_foot"]
    m_tot = par["m_trunk"] + m_leg
    l_tot = par["l_thigh"] + par["l_shank"] + par["l_foot"]
    return {"m_tot": m_tot, "eta": m_leg / m_tot, "l_tot": l_tot,
            "gamma": par["l_thigh"] / par["l_foot"], "epsilon": par["l_0"] / l_tot,
            "beta": par["beta"], "k_lin": par["k_lin"], "b_over_k": par["b_lin"] / par["k_lin"]}


def table_4_3() -> dict[str, float]:
    """Table 4.3's printed set: the pantograph model file's defaults."""
    d = load_model("pantograph").default_params()
    return {k: float(d[k]) for k in PARAMETER_NAMES}


# thesis Table 4.2's printed optimum, in its unit (read here as sqrt(g / l_tot))
TABLE_4_2 = {"swing_alpha": 3.16, "swing_l": 8.77, "stance_alpha": 1.03, "stance_l": 3.37,
             "damping_ratio": 0.1506}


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
        self._D = sp.lambdify(args, sp.hessian(me.rayleigh, list(me.qd)), "numpy")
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

    def frequencies(self, par: dict[str, float], g: float = G_SI,
                    units: str | Reading = DEFAULT_UNITS,
                    swing_length: float | None = None) -> dict:
        """Swing and stance eigenfrequencies of a design set read in `units`; the swing block
        at the rest configuration of leg length `swing_length` (default l_0)."""
        import scipy.linalg as sl

        R = reading(units)
        mp = R.model_parameters(par)
        p = self.pvec(mp, g)
        q = self.rest_configuration(p)
        b, j = slice(0, 2), slice(2, 4)
        M = np.asarray(self._M(q, p, [0.0]), float)
        K = np.asarray(self._K(q, p, [0.0]), float)
        D = np.asarray(self._D(q, p, [0.0]), float)
        q_sw, p_sw = q, p
        if swing_length is not None:
            p_sw = self.pvec(dict(mp, l_0=swing_length), g)
            q_sw = self.rest_configuration(p_sw)
        M_sw = np.asarray(self._M(q_sw, p_sw, [0.0]), float)[j, j]
        Jt_sw = np.asarray(self._Jtask(q_sw, p_sw, [0.0]), float)[:, 2:]
        Jt = np.asarray(self._Jtask(q, p, [0.0]), float)[:, 2:]

        lam_sw, V_sw = sl.eigh(K[j, j], M_sw)            # V^T M V = I
        Jr = np.asarray(self._Jtoe(q, p, [0.0]), float)
        Phi = np.linalg.solve(Jr[:, j], Jr[:, b])
        Mst = M[b, b] - M[b, j] @ Phi - Phi.T @ M[b, j].T + Phi.T @ M[j, j] @ Phi
        Kst = Phi.T @ K[j, j] @ Phi
        lam_st, V_st = sl.eigh(Kst, Mst)
        l0 = par["l_0"]

        def angle_first(task, V):
            # task-space direction of each mode: (d alpha_leg, d l / l_0)
            d = task @ V
            ang = np.abs(d[0]) / np.hypot(d[0], d[1] / l0)
            return int(np.argmax(ang))

        # stance modes: hip displacement dq_b maps to task-space (alpha, l) by -Jt Phi
        ia_sw = angle_first(Jt_sw, V_sw)
        ia_st = angle_first(-Jt @ Phi, V_st)
        w = {"swing_alpha": np.sqrt(lam_sw[ia_sw]), "swing_l": np.sqrt(lam_sw[1 - ia_sw]),
             "stance_alpha": np.sqrt(lam_st[ia_st]), "stance_l": np.sqrt(lam_st[1 - ia_st])}
        w = {k: float(v) for k, v in w.items()}
        v = V_sw[:, ia_sw]
        zeta = float(v @ D[j, j] @ v / (2 * w["swing_alpha"]))
        L = R.length_scale(par)
        unit = np.sqrt(g / L)
        return {"frequencies_rad_s": w,
                "frequencies_dimensionless": {k: x / unit for k, x in w.items()},
                "frequency_unit": f"sqrt(g / {R.length}) = {unit:.6g} rad/s (g = {g}, "
                                  f"{R.length} = {L:.6g} m)",
                "damping_ratio_swing_alpha": zeta, "units": R.name,
                "joint_stiffness_N_m_per_rad": mp["k_lin"],
                "joint_damping_N_m_s_per_rad": mp["b_lin"]}

    def toe_mass(self, par: dict[str, float], g: float = G_SI) -> float:
        """Effective vertical mass at the toe, ((J M^-1 J^T)^-1)_yy at rest: the mass a
        touchdown impulse stops (the nc_hopper's m_f)."""
        p = self.pvec(par, g)
        q = self.rest_configuration(p)
        M = np.asarray(self._M(q, p, [0.0]), float)
        J = np.asarray(self._Jtoe(q, p, [0.0]), float)
        return float(np.linalg.inv(J @ np.linalg.solve(M, J.T))[1, 1])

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
    leg = m.legs[0] if len(m.legs) == 1 else None
    if m.nq != 4 or leg is None or [str(c) for c in m.q] != [
            str(m.forward), str(m.vertical), str(leg.angle), str(leg.length)]:
        raise ModelError(f"target model {m.name}: the targets need a one-legged SLIP on the "
                         "coordinates (forward, vertical, leg angle, leg length); its "
                         f"coordinates are ({', '.join(map(str, m.q))}) with "
                         f"{len(m.legs)} leg(s)")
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
    if not np.all(np.linalg.eigvalsh(M[j, j]) > 1e-12 * np.max(np.abs(M))):
        raise ModelError(f"target model {m.name}: its leg angle and length carry no mass (a "
                         "massless leg), so it has no swing eigenfrequencies; use a SLIP with "
                         "a foot mass (nc_hopper)")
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
    units: str = DEFAULT_UNITS
    swing_ratio: float = 1.0
    g: float = G_SI


# the thesis's acceptance (issue 19): swing leg angle within 1 %, stance frequencies within 3 %
TOLERANCES = {"swing_alpha": 0.01, "stance_alpha": 0.03, "stance_l": 0.03}


def target_errors(achieved: dict, targets: dict) -> dict[str, float]:
    """Relative errors (achieved - target) / target of the frequencies and the damping ratio."""
    a = achieved["frequencies_dimensionless"]
    e = {k: (a[k] - targets[k]) / targets[k] for k in FREQ_KEYS}
    e["damping_ratio"] = ((achieved["damping_ratio_swing_alpha"]
                           - targets["damping_ratio_swing_alpha"])
                          / targets["damping_ratio_swing_alpha"])
    return e


def reaches_targets(errors: dict[str, float]) -> bool:
    return all(abs(errors[k]) <= tol for k, tol in TOLERANCES.items())
