"""Non-conservative SLIP hopper (thesis sections 3.1-3.2, MODELS.md item 4).

Body point mass m_b at (x, y) (no rotation), foot point mass m_f at the end of a leg of length l
and angle alpha from the downward vertical (counter-clockwise positive):

    r_b = (x, y),    r_f = (x + l sin(alpha), y - l cos(alpha))            (3.1)

A radial spring k_l with damper b_l acts on l, a polar spring k_alpha with damper b_alpha acts
on alpha around the body:

    U_e = k_alpha/2 (alpha - alpha_0)^2 + k_l/2 (l - l_0 - s l_thrust)^2    (3.6, corrected)
    d   = (0, 0, b_alpha dalpha, b_l dl)                                    (3.7)

where s = 1 from the thrust event (dl = 0 in stance) until liftoff, else 0. Gravity g along -y.
Touchdown removes the foot velocity (impulse map 3.11); liftoff when the foot's vertical contact
force vanishes. Units are dimensionless (m_tot = m_b + m_f, l_0, g). The defaults reproduce the
eigenfrequencies of thesis Table 3.1: swing angle sqrt(k_alpha/(m_f l_0^2)) = sqrt(10), swing
length sqrt(k_l/m_f) = 10, stance length ~ sqrt(k_l/m_tot) = 3.33, swing damping ratio
b_alpha/(2 sqrt(k_alpha m_f l_0^2)) = 0.1581. b_l is not stated in the thesis: b_l = 1.0 gives
the polar spring's damping-to-stiffness ratio 0.1 (assumed).
"""
from sympy import cos, sin

from slipgen.model import Template

model = Template("nc_hopper", "one leg with foot mass, damped radial and polar springs, thrust")
x, y, alpha, l = model.coordinates("x y alpha l")

m_b = model.parameter("m_b", 0.9, "m_tot", "body mass")
m_f = model.parameter("m_f", 0.1, "m_tot", "foot point mass")
k_l = model.parameter("k_l", 10.0, "m_tot g / l_0", "radial leg spring stiffness")
k_alpha = model.parameter("k_alpha", 1.0, "m_tot g l_0 / rad^2", "polar (hip) spring stiffness")
b_l = model.parameter("b_l", 1.0, "m_tot sqrt(g / l_0)", "radial damping (assumed, see docstring)")
b_alpha = model.parameter("b_alpha", 0.1, "m_tot l_0^2 sqrt(g / l_0) / rad^2", "polar damping")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
alpha_0 = model.parameter("alpha_0", 0.0, "rad", "polar spring rest angle", lower=None)
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
l_thrust = model.control("l_thrust", 0.1, "l_0", "rest-length increase from thrust to liftoff")
model.set_gravity(g)

model.point_mass("body", m_b, (x, y))
foot = model.point_mass("foot", m_f, (x + l * sin(alpha), y - l * cos(alpha)))
leg = model.leg("leg", foot=foot, hip=(x, y), length=l, angle=alpha)

model.spring("leg_spring", k_l, l, rest=l_0 + leg.thrust * l_thrust)
model.spring("hip_spring", k_alpha, alpha, rest=alpha_0)
model.damper("leg_damper", b_l, l)
model.damper("hip_damper", b_alpha, alpha)

model.gait("HP", "hop", summary="hopping in place",
           seed={"apex": {"y": 1.5}, "controls": {"l_thrust": 0.2}, "fix": {"y": 1.5}})
model.gait("G2", "hop", summary="galloping forward with swing-leg retraction (from HP)",
           seed={"apex": {"y": 1.1554494313, "alpha": -0.085331895, "l": 1.0488813105,
                          "dx": 1.9793297601, "dalpha": 2.0046041514, "dl": 0.1396442813},
                 "controls": {"l_thrust": 0.5016928048}, "fix": {"dx": 2.0}})
