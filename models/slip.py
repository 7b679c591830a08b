"""Blickhan's spring-mass runner (SLIP; Blickhan 1989, MODELS.md item 1).

Point mass m at (x, y) on a massless leg spring of stiffness k and rest length l_0. Stance: the
foot is pinned and the body moves in the spring potential U = k/2 (l - l_0)^2 with
l = |r_body - r_foot|. Flight: a ballistic body; the leg is put at the angle of attack alpha_td
(from the downward vertical) at liftoff and held there, so touchdown happens when
y = l_0 cos(alpha_td). Liftoff when the spring is back at l_0. Conservative; the apex return map
at fixed energy is one-dimensional.

Defaults in SI units are the classic self-stable running case of Seyfarth et al. 2002
("A movement criterion for running"): m = 80 kg, k = 20 kN/m, l_0 = 1 m, angle of attack 68 deg
from the horizontal, i.e. alpha_td = 22 deg = 0.38397 rad from the vertical.
"""
from slipgen.model import SwingFixed, Template

model = Template("slip", "Blickhan's spring-mass runner, fixed angle of attack")
x, y, alpha, l = model.coordinates("x y alpha l")

m = model.parameter("m", 80.0, "kg", "body mass")
k = model.parameter("k", 20000.0, "N/m", "leg spring stiffness")
l_0 = model.parameter("l_0", 1.0, "m", "leg rest length")
g = model.parameter("g", 9.81, "m/s^2", "gravitational acceleration")
alpha_td = model.parameter("alpha_td", 0.383972435, "rad",
                           "angle of attack from the downward vertical", lower=None)
model.set_gravity(g)

model.point_mass("body", m, (x, y))
model.massless_leg("leg", hip=(x, y), angle=alpha, length=l, flight_length=l_0,
                   swing=SwingFixed(alpha_td))
model.spring("leg_spring", k, l, rest=l_0)

model.gait("run", "hop", summary="running with a fixed angle of attack (select by energy)",
           seed={"apex": {"y": 1.0, "dx": 5.0, "alpha": 0.383972435},
                 "fix": {"energy": 1784.8}})
