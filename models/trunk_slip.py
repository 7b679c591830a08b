"""SLIP with a pitching trunk: a rigid trunk, a leg with a light foot, hip at the centre of mass.

Trunk of mass m_b and inertia I_b (about its centre of mass) at (x, y), pitch phi
(counter-clockwise positive); the hip is at the trunk's centre of mass. Foot point mass m_f at
the end of a leg of length l and absolute angle alpha from the downward vertical:

    r_b = (x, y),   r_f = (x + l sin(alpha), y - l cos(alpha))

A radial spring k_l with damper b_l acts on l; a hip spring k_h with damper b_h acts on the
hip angle alpha - phi between leg and trunk (its torque turns the trunk the other way):

    T   = m_b/2 (dx^2 + dy^2) + I_b/2 dphi^2 + m_f/2 |dr_f|^2
    U_e = k_l/2 (l - l_0 - s l_thrust)^2 + k_h/2 (alpha - phi - alpha_0)^2
    d   = (0, 0, -b_h (dalpha - dphi), b_h (dalpha - dphi), b_l dl)

with s = 1 from the thrust event (dl = 0 in stance) until liftoff. Gravity g along -y; the
touchdown impulse removes the foot's velocity. Units m_tot = m_b + m_f, l_0, g. With phi held
at 0 this is nc_hopper with k_alpha = k_h; the trunk adds the pitch mode of the hip spring,
sqrt(k_h (1/I_b + 1/(m_f l_0^2))) in flight.
"""
from sympy import cos, sin

from slipgen.model import Template

model = Template("trunk_slip", "pitching trunk, hip at the centre of mass, one leg with a foot")
x, y, phi, alpha, l = model.coordinates("x y phi alpha l")
model.roles(vertical=y, horizontal=x)

m_b = model.parameter("m_b", 0.9, "m_tot", "trunk mass")
I_b = model.parameter("I_b", 0.1, "m_tot l_0^2", "trunk inertia about its centre of mass")
m_f = model.parameter("m_f", 0.1, "m_tot", "foot point mass")
k_l = model.parameter("k_l", 10.0, "m_tot g / l_0", "radial leg spring stiffness")
k_h = model.parameter("k_h", 1.0, "m_tot g l_0 / rad^2", "hip spring between leg and trunk")
b_l = model.parameter("b_l", 1.0, "m_tot sqrt(g / l_0)", "radial damping")
b_h = model.parameter("b_h", 0.1, "m_tot l_0^2 sqrt(g / l_0) / rad^2", "hip damping")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
alpha_0 = model.parameter("alpha_0", 0.0, "rad", "hip spring rest angle", lower=None)
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
l_thrust = model.control("l_thrust", 0.2, "l_0", "rest-length increase from thrust to liftoff")
model.set_gravity(g)

model.rigid_body("trunk", m_b, I_b, (x, y), phi)
foot = model.point_mass("foot", m_f, (x + l * sin(alpha), y - l * cos(alpha)))
leg = model.leg("leg", foot=foot, hip=(x, y), length=l, angle=alpha)

model.spring("leg_spring", k_l, l, rest=l_0 + leg.thrust * l_thrust)
model.spring("hip_spring", k_h, alpha - phi, rest=alpha_0)
model.damper("leg_damper", b_l, l)
model.damper("hip_damper", b_h, alpha - phi)

model.gait("HP", "hop", summary="hopping in place",
           seed={"apex": {"y": 1.5}, "controls": {"l_thrust": 0.2}, "fix": {"y": 1.5}})
