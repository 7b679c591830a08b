"""Gan et al. 2018b's biped: two massless swing legs on one body (MODELS.md item 3).

Body point mass m at (x, y); legs i in {R, L} of angle alpha_i and length l_i, each a massless
leg as in extended_slip_hopper: in stance a spring U_i = k/2 (l_i - l_0)^2 with the foot pinned,
in flight l_i held at l_0 and

    alpha_i'' = -w^2 (alpha_i - alpha_0) - (cos(alpha_i) a_x + sin(alpha_i) a_y) / l_i,

where (a_x, a_y) is the body acceleration produced by the stance leg (gravity excluded), so a
swing leg feels the other leg's push. Conservative; k = 20, w^2 = 5, m = l_0 = g = 1.
"""
from slipgen.model import SwingSpring, Template

model = Template("extended_slip_biped", "Gan et al.'s passive biped, massless swing legs")
x, y, alpha_R, l_R, alpha_L, l_L = model.coordinates("x y alpha_R l_R alpha_L l_L")

m = model.parameter("m", 1.0, "m_tot", "body mass")
k = model.parameter("k", 20.0, "m_tot g / l_0", "leg spring stiffness")
w2 = model.parameter("omega_sq", 5.0, "g / l_0", "squared swing frequency of the leg angles")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
alpha_0 = model.parameter("alpha_0", 0.0, "rad", "rest angle of the swing", lower=None)
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
model.set_gravity(g)

model.point_mass("body", m, (x, y))
for side, a, l in (("R", alpha_R, l_R), ("L", alpha_L, l_L)):
    model.massless_leg(side, hip=(x, y), angle=a, length=l, flight_length=l_0,
                       swing=SwingSpring(w2, alpha_0))
    model.spring(f"leg_spring_{side}", k, l, rest=l_0)

model.gait("RP", "single_stance", summary="running in place (legs half a stride apart)",
           seed={"apex": {"y": 1.1}, "fix": {"y": 1.1}})
model.gait("HP", "hop", summary="hopping in place, legs in phase",
           seed={"apex": {"y": 1.1}, "fix": {"y": 1.1}})
