"""Two vertical legs under one body, no horizontal coordinate (a test model, not shipped).

Body of mass m_b at height y; legs R and L hang straight down from it, each with a foot point
mass m_f at y - l_i and a radial spring k_l on l_i (rest l_0 + thrust_i u_i, a control per
leg), a damper b_l on l_R and a force f (a control, declared as a torque on l_L):

    r_b = (0, y),   r_i = (0, y - l_i),   T = m_b/2 dy^2 + m_f/2 sum_i (dy - dl_i)^2

The feet cannot move sideways, so a contact constrains only their height (contact rows [1]).
The swap R <-> L is not a symmetry (the damper and the force are on one leg only).
"""
from slipgen.model import Template

model = Template("vertical_pair", "two vertical legs with feet, no horizontal coordinate")
y, l_R, l_L = model.coordinates("y l_R l_L")
model.roles(vertical=y)

m_b = model.parameter("m_b", 0.8, "m_tot", "body mass")
m_f = model.parameter("m_f", 0.1, "m_tot", "foot point mass (each)")
k_l = model.parameter("k_l", 20.0, "m_tot g / l_0", "radial leg spring stiffness")
b_l = model.parameter("b_l", 0.5, "m_tot sqrt(g / l_0)", "damping on the right leg")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
u_R = model.control("u_R", 0.1, "l_0", "thrust of the right leg")
u_L = model.control("u_L", 0.1, "l_0", "thrust of the left leg")
f = model.control("f", 0.0, "m_tot g", "force along the left leg")
model.set_gravity(g)

model.point_mass("body", m_b, (0, y))
for name, l, u in (("R", l_R, u_R), ("L", l_L, u_L)):
    foot = model.point_mass(f"foot_{name}", m_f, (0, y - l))
    leg = model.leg(name, foot=foot, hip=(0, y), length=l, angle=0)
    model.spring(f"spring_{name}", k_l, l, rest=l_0 + leg.thrust * u)
model.damper("damper_R", b_l, l_R)
model.torque("push_L", f, l_L)
