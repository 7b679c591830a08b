"""Three-segment pantograph leg (thesis chapter 4, with the corrections of MODELS.md).

Trunk point mass m_trunk at the hip (x, y). Thigh (length l1, mass m1) at absolute angle q1 from
the downward vertical; knee angle q3 = beta (q2 - q1) set by the pulley; shank (l2, m2) at
absolute angle q1 + q3; foot (l3, m3) kept parallel to the thigh (absolute angle q1) by the
pantograph; toe at the end of the foot. With e(t) = (sin t, -cos t):

    knee  = hip + l1 e(q1),  ankle = knee + l2 e(q1 + q3),  toe = ankle + l3 e(q1)

and with l2 = l1 + l3 = L, toe = hip + 2 L cos(q3/2) e(q1 + q3/2): task coordinates
alpha_leg = q1 + q3/2 = (1 - beta/2) q1 + beta/2 q2 and l = L sqrt(2 (1 + cos(q3))) (4.10, with
the sign corrected). Segments are rigid bodies with CoM at mid-length and inertia
I_i = rho_i^2 m_i l_i^2 / 4 (4.18). Springs k1 = k_lin on q1 and k2 = alpha k_lin on q2, dampers
b_lin and alpha b_lin, with rest angles from the inverse kinematics of the desired rest leg
(alpha_0, l_des), l_des = l_0 + s l_thrust (s = 1 from thrust to liftoff):

    q3_0 = knee 2 acos(l_des / l_tot),  q1_0 = alpha_0 - q3_0 / 2,  q2_0 = q1_0 + q3_0 / beta

with l_tot = l1 + l2 + l3. Past the straight leg (l_des > l_tot) the rest length folds back by
the excess and the knee bends the other way (thesis 4.2): q3_0 = -knee 2 acos(2 - l_des/l_tot).
knee = +1 is the branch with q3 > 0 ((4.13)); -1 the other ((4.14)).

Units: SI; the defaults are Table 4.3's values read literally (k_lin in N m/rad, b_lin in
N m s/rad, g = 1 m/s^2 as printed; slipgen.design's `si` reading). Under the thesis's own
reading (`slipgen design pantograph --units thesis`, which reproduces its Table 4.2) k_lin and
b_lin are linear at the leg length l_tot, so the joint springs are k_lin l_tot^2 and
b_lin l_tot^2 with g = 9.81: `--set k_lin=0.474054,b_lin=0.00695688,g=9.81`.
"""
from sympy import Piecewise, acos, cos, sin

from slipgen.model import Template

model = Template("pantograph", "three-segment pantograph leg with pulley-coupled knee")
x, y, q1, q2 = model.coordinates("x y q1 q2")

m_trunk = model.parameter("m_trunk", 0.2623, "kg", "trunk point mass (quarter body)")
m1 = model.parameter("m_thigh", 0.0472, "kg", "thigh mass")
m2 = model.parameter("m_shank", 0.1224, "kg", "shank mass")
m3 = model.parameter("m_foot", 0.0075, "kg", "foot mass")
l1 = model.parameter("l_thigh", 0.0500, "m", "thigh length")
l2 = model.parameter("l_shank", 0.1154, "m", "shank length")
l3 = model.parameter("l_foot", 0.0654, "m", "foot length")
k_lin = model.parameter("k_lin", 8.8993, "N m/rad", "hip spring stiffness k1 (on q1)")
b_lin = model.parameter("b_lin", 0.1306, "N m s/rad", "hip damping b1 (on q1)")
beta = model.parameter("beta", 0.4260, "1", "pulley ratio, q3 = beta (q2 - q1)")
alpha = model.parameter("alpha", 0.2706, "1", "spring ratio, k2 = alpha k_lin, b2 = alpha b_lin")
l_0 = model.parameter("l_0", 0.1985, "m", "rest leg length")
alpha_0 = model.parameter("alpha_0", 0.0, "rad", "rest leg angle", lower=None)
g = model.parameter("g", 1.0, "m/s^2", "gravitational acceleration (Table 4.3 prints 1)")
rho1 = model.parameter("rho_thigh", 2.0, "1", "thigh point-mass spread, I = rho^2 m l^2 / 4")
rho2 = model.parameter("rho_shank", 0.125, "1", "shank point-mass spread")
rho3 = model.parameter("rho_foot", 1.0, "1", "foot point-mass spread")
knee = model.parameter("knee", 1.0, "1", "knee branch: +1 (q3 > 0) or -1", lower=-1, upper=1)
l_thrust = model.control("l_thrust", 0.0, "m", "rest-length increase from thrust to liftoff")
model.set_gravity(g)


def e(t):
    return (sin(t), -cos(t))


q3 = beta * (q2 - q1)
hip = (x, y)
knee_pt = (x + l1 * e(q1)[0], y + l1 * e(q1)[1])
ankle = (knee_pt[0] + l2 * e(q1 + q3)[0], knee_pt[1] + l2 * e(q1 + q3)[1])
toe = (ankle[0] + l3 * e(q1)[0], ankle[1] + l3 * e(q1)[1])

model.point_mass("trunk", m_trunk, hip)
model.rigid_body("thigh", m1, rho1 ** 2 * m1 * l1 ** 2 / 4,
                 (x + l1 / 2 * e(q1)[0], y + l1 / 2 * e(q1)[1]), q1)
model.rigid_body("shank", m2, rho2 ** 2 * m2 * l2 ** 2 / 4,
                 (knee_pt[0] + l2 / 2 * e(q1 + q3)[0], knee_pt[1] + l2 / 2 * e(q1 + q3)[1]),
                 q1 + q3)
model.rigid_body("foot", m3, rho3 ** 2 * m3 * l3 ** 2 / 4,
                 (ankle[0] + l3 / 2 * e(q1)[0], ankle[1] + l3 / 2 * e(q1)[1]), q1)
leg = model.leg("leg", foot=toe, hip=hip, angle=q1 + q3 / 2)

l_tot = l1 + l2 + l3
l_des = l_0 + leg.thrust * l_thrust
q3_rest = Piecewise((knee * 2 * acos(l_des / l_tot), l_des <= l_tot),
                    (-knee * 2 * acos(2 - l_des / l_tot), True))
q1_rest = alpha_0 - q3_rest / 2
q2_rest = q1_rest + q3_rest / beta
model.spring("hip_spring", k_lin, q1, rest=q1_rest)
model.spring("pulley_spring", alpha * k_lin, q2, rest=q2_rest)
model.damper("hip_damper", b_lin, q1)
model.damper("pulley_damper", alpha * b_lin, q2)

model.gait("HP", "hop", summary="hopping in place with thrust",
           seed={"apex": {"y": 0.25}, "controls": {"l_thrust": 0.008}, "fix": {"y": 0.25}})
