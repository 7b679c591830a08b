"""Non-conservative SLIP biped (thesis section 3.4, MODELS.md item 5).

Two identical legs of the nc_hopper kind (foot point mass m_f, radial spring k_l with damper b_l,
polar spring k_alpha with damper b_alpha) on one body m_b at (x, y):

    r_f,i = (x + l_i sin(alpha_i), y - l_i cos(alpha_i)),  i in {R, L}            (3.18)
    U_e = sum_i k_alpha/2 (alpha_i - alpha_0)^2 + k_l/2 (l_i - l_0 - s_i l_thrust)^2

Thrust switch s_i = 1 from leg i's thrust event (dl_i = 0) until its liftoff. One l_thrust for
both legs (thesis). Parameters of Gan et al. 2018b as used by the thesis: m_b = 1 kg, m_f = 0.1 kg
per foot, k_l = 20 m_b g / l_0, k_alpha from w_alpha^2 = k_alpha / (m_f l_0^2) = 5, normalised by
m_tot = m_b + 2 m_f = 1.2 kg (dimensionless: m_b = 0.8333, m_f = 0.0833, k_l = 16.667,
k_alpha = 0.41667). Damping is not stated: b/k = 0.1 for both springs (assumed).

Swing through the ground: the legs are not massless legs of fixed flight length (a foot mass,
the swing length set by the damped leg spring), but they cannot be shortened to clear the
ground either, and the thesis (section 3.3.5, Fig. 3.6, "Running biped with foot moving through
ground") says of this biped that "the swing of the foot through the ground must not be detected
as a touchdown": a swing foot may pass below the ground, only the scheduled touchdown counts.
"""
from sympy import cos, sin

from slipgen.model import Template

model = Template("nc_biped", "two legs with foot masses, damped springs, shared thrust")
x, y, alpha_R, l_R, alpha_L, l_L = model.coordinates("x y alpha_R l_R alpha_L l_L")

m_b = model.parameter("m_b", 1 / 1.2, "m_tot", "body mass")
m_f = model.parameter("m_f", 0.1 / 1.2, "m_tot", "foot point mass (each)")
k_l = model.parameter("k_l", 20 / 1.2, "m_tot g / l_0", "radial leg spring stiffness")
k_alpha = model.parameter("k_alpha", 0.5 / 1.2, "m_tot g l_0 / rad^2", "polar spring stiffness")
b_l = model.parameter("b_l", 2 / 1.2, "m_tot sqrt(g / l_0)", "radial damping (assumed b/k = 0.1)")
b_alpha = model.parameter("b_alpha", 0.05 / 1.2, "m_tot l_0^2 sqrt(g / l_0) / rad^2",
                          "polar damping (assumed b/k = 0.1)")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
alpha_0 = model.parameter("alpha_0", 0.0, "rad", "polar spring rest angle", lower=None)
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
l_thrust = model.control("l_thrust", 0.1, "l_0", "rest-length increase from thrust to liftoff")
model.set_gravity(g)
model.swing_through_ground(True, massive_feet=True)     # thesis section 3.3.5 (above)

model.point_mass("body", m_b, (x, y))
for side, a, l in (("R", alpha_R, l_R), ("L", alpha_L, l_L)):
    foot = model.point_mass(f"foot_{side}", m_f, (x + l * sin(a), y - l * cos(a)))
    leg = model.leg(side, foot=foot, hip=(x, y), length=l, angle=a)
    model.spring(f"leg_spring_{side}", k_l, l, rest=l_0 + leg.thrust * l_thrust)
    model.spring(f"hip_spring_{side}", k_alpha, a, rest=alpha_0)
    model.damper(f"leg_damper_{side}", b_l, l)
    model.damper(f"hip_damper_{side}", b_alpha, a)

model.gait("RP", "single_stance", summary="running in place (legs half a stride apart)",
           seed={"apex": {"y": 1.3}, "controls": {"l_thrust": 0.1}, "fix": {"y": 1.3}})
model.gait("HP", "hop", summary="hopping in place, legs in phase",
           seed={"apex": {"y": 1.3}, "controls": {"l_thrust": 0.1}, "fix": {"y": 1.3}})
model.gait("G2", "hop", summary="galloping, legs in phase, swing-leg retraction (from HP)",
           seed={"apex": {"y": 1.6120948704, "alpha_R": -0.0357423003, "l_R": 1.0129482735,
                          "alpha_L": -0.0357423003, "l_L": 1.0129482735, "dx": 1.9899303695,
                          "dalpha_R": 1.728335034, "dl_R": 0.0027228161,
                          "dalpha_L": 1.728335034, "dl_L": 0.0027228161},
                 "controls": {"l_thrust": 0.4054151998}, "fix": {"dx": 2.0}})
model.gait("R2", "single_stance", summary="running with swing-leg retraction (from RP)",
           seed={"apex": {"y": 1.0177913711, "alpha_R": 0.4994862737, "l_R": 1.0022178478,
                          "alpha_L": -0.7034781309, "l_L": 0.9985419098, "dx": 1.4951286131,
                          "dalpha_R": -0.0190926627, "dl_R": -0.0059879256,
                          "dalpha_L": 0.0756659018, "dl_L": 0.0070700431},
                 "controls": {"l_thrust": 0.1927115257}, "fix": {"dx": 1.5}})
