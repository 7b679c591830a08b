"""A 7-dof planar quadruped for compile-time measurements (benchmarks; not a shipped template).

Trunk: rigid body of mass m_b and inertia j_b at (x, y), pitch phi. Front and hind hips at
(x, y) +- d (cos phi, sin phi); each leg of the nc_hopper kind (foot point mass m_f at the end of
a leg of length l_i and absolute angle alpha_i from the downward vertical):

    hip_i  = (x + s_i d cos(phi), y + s_i d sin(phi)),          s_F = +1, s_H = -1
    foot_i = hip_i + l_i (sin(alpha_i), -cos(alpha_i))

A radial spring k_l with damper b_l on l_i (rest l_0 + thrust), a hip spring k_alpha with
damper b_alpha on the relative angle alpha_i - phi. Gravity g along -y.
"""
from sympy import cos, sin

from slipgen.model import Template

model = Template("quad7", "planar quadruped: pitching trunk, front and hind legs with feet")
x, y, phi, alpha_F, l_F, alpha_H, l_H = model.coordinates("x y phi alpha_F l_F alpha_H l_H")

m_b = model.parameter("m_b", 0.8, "m_tot", "trunk mass")
j_b = model.parameter("j_b", 0.2, "m_tot l_0^2", "trunk inertia about its centre of mass")
m_f = model.parameter("m_f", 0.1, "m_tot", "foot point mass (each)")
d = model.parameter("d", 0.75, "l_0", "hip distance from the centre of mass")
k_l = model.parameter("k_l", 20.0, "m_tot g / l_0", "radial leg spring stiffness")
k_alpha = model.parameter("k_alpha", 1.0, "m_tot g l_0 / rad^2", "hip spring stiffness")
b_l = model.parameter("b_l", 2.0, "m_tot sqrt(g / l_0)", "radial damping")
b_alpha = model.parameter("b_alpha", 0.1, "m_tot l_0^2 sqrt(g / l_0) / rad^2", "hip damping")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
l_thrust = model.control("l_thrust", 0.1, "l_0", "rest-length increase from thrust to liftoff")
model.set_gravity(g)

model.rigid_body("trunk", m_b, j_b, (x, y), phi)
for side, sgn, a, l in (("F", 1, alpha_F, l_F), ("H", -1, alpha_H, l_H)):
    hip = (x + sgn * d * cos(phi), y + sgn * d * sin(phi))
    foot = model.point_mass(f"foot_{side}", m_f, (hip[0] + l * sin(a), hip[1] - l * cos(a)))
    leg = model.leg(side, foot=foot, hip=hip, length=l, angle=a)
    model.spring(f"leg_spring_{side}", k_l, l, rest=l_0 + leg.thrust * l_thrust)
    model.spring(f"hip_spring_{side}", k_alpha, a - phi, rest=0)
    model.damper(f"leg_damper_{side}", b_l, l)
    model.damper(f"hip_damper_{side}", b_alpha, a - phi)
