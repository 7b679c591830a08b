"""Extended SLIP one-leg hopper (after Gan et al. 2018b; thesis 3.5.2, MODELS.md item 2).

Body point mass m at (x, y); a massless leg of angle alpha (from the downward vertical) and
length l, foot at (x + l sin(alpha), y - l cos(alpha)).

Stance: the foot is pinned; the leg spring U = k/2 (l - l_0)^2 pushes the body, alpha and l
follow the body kinematically. Flight: l is held at l_0 and the leg swings as

    alpha'' = -w^2 (alpha - alpha_0) - (cos(alpha) a_x + sin(alpha) a_y) / l,

(a_x, a_y) the body acceleration caused by legs in stance, gravity excluded (zero here in flight).
At touchdown dalpha, dl take the values the pinned foot implies; at liftoff (spring back at l_0)
dl is reset to 0. Conservative. The thesis gives it the nc_hopper's swing-angle and stance-length
frequencies: w^2 = 10, k = 100/9 (m = l_0 = g = 1).
"""
from slipgen.model import SwingSpring, Template

model = Template("extended_slip_hopper", "massless leg with swing dynamics, conservative")
x, y, alpha, l = model.coordinates("x y alpha l")

m = model.parameter("m", 1.0, "m_tot", "body mass")
k = model.parameter("k", 100 / 9, "m_tot g / l_0", "leg spring stiffness")
w2 = model.parameter("omega_sq", 10.0, "g / l_0", "squared swing frequency of the leg angle")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
alpha_0 = model.parameter("alpha_0", 0.0, "rad", "rest angle of the swing", lower=None)
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
model.set_gravity(g)

model.point_mass("body", m, (x, y))
model.massless_leg("leg", hip=(x, y), angle=alpha, length=l, flight_length=l_0,
                   swing=SwingSpring(w2, alpha_0))
model.spring("leg_spring", k, l, rest=l_0)

model.gait("HP", "hop", summary="hopping in place",
           seed={"apex": {"y": 1.2}, "fix": {"y": 1.2}})
