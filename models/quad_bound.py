"""Planar quadruped bounding (after Gan, Jiao and Remy 2018a, "On the dynamic similarity
between bipeds and quadrupeds: a case study on bounding").

A rigid trunk of mass m and inertia I_b about its centre of mass at (x, y), pitch phi. Front
(F) and hind (H) legs, each standing for a pair of legs, are massless legs at the hips

    h_F = (x + d cos(phi), y + d sin(phi)),   h_H = (x - d cos(phi), y - d sin(phi)),

with absolute angles alpha_F, alpha_H from the downward vertical and lengths l_F, l_H; the
foot is at h + l (sin(alpha), -cos(alpha)). In stance a leg is a spring k on its length,
U = k/2 (l - l_0)^2, with its foot pinned and no hip torque. In flight its length is held at
l_0 and its angle obeys the swing law of a vanishing virtual foot with a hip spring of squared
frequency w^2 toward the trunk's pitch,

    alpha'' = -w^2 (alpha - phi) - e_t . h'' / l      (e_t = (cos(alpha), sin(alpha)))

so the swing legs do not act on the trunk. Conservative: the energy is a first integral.
The front/hind mirror (x -> -x, phi -> -phi, alpha_F <-> -alpha_H, l_F <-> l_H, legs F <-> H)
maps the model onto itself; it makes 'swap' (bounding: the hind half stride is the mirror of
the front one) and 'tied' (pronking: both legs together, phi = 0) patterns. Units m, l_0, g;
k = 20 per leg pair, w^2 = 5 as Gan et al.'s biped, d = 0.5 l_0, I_b = 0.8 m d^2 (with
I_b = m d^2 the hips decouple and bounding is the biped's running).
"""
from sympy import cos, sin

from slipgen.model import SwingSpring, Template

model = Template("quad_bound", "planar quadruped: pitching trunk, front and hind massless legs")
x, y, phi, alpha_F, l_F, alpha_H, l_H = model.coordinates("x y phi alpha_F l_F alpha_H l_H")
model.roles(vertical=y, horizontal=x)

m = model.parameter("m", 1.0, "m", "trunk mass")
I_b = model.parameter("I_b", 0.2, "m l_0^2", "trunk inertia about its centre of mass")
d = model.parameter("d", 0.5, "l_0", "distance of each hip from the centre of mass")
k = model.parameter("k", 20.0, "m g / l_0", "leg spring stiffness (each leg pair)")
w2 = model.parameter("omega_sq", 5.0, "g / l_0", "squared swing frequency of the leg angles")
l_0 = model.parameter("l_0", 1.0, "l_0", "leg rest length")
g = model.parameter("g", 1.0, "g", "gravitational acceleration")
model.set_gravity(g)

model.rigid_body("trunk", m, I_b, (x, y), phi)
for side, s, a, l in (("F", 1, alpha_F, l_F), ("H", -1, alpha_H, l_H)):
    model.massless_leg(side, hip=(x + s * d * cos(phi), y + s * d * sin(phi)), angle=a,
                       length=l, flight_length=l_0, swing=SwingSpring(w2, phi))
    model.spring(f"leg_spring_{side}", k, l, rest=l_0)

model.symmetry("mirror", legs={"F": "H"},
               states={x: -x, phi: -phi, alpha_F: -alpha_H, alpha_H: -alpha_F, l_F: l_H,
                       l_H: l_F})

model.gait("PR", "hop", summary="pronking in place (both leg pairs together, no pitch)",
           seed={"apex": {"y": 1.1}, "fix": {"y": 1.1}})
model.gait("BD", "events:TD_F LO_F TD_H LO_H Apex",
           summary="bounding: front stance, hind stance, one flight phase",
           # found by `slipgen seed quad_bound --gait BD --fix y=1.2 --samples 128`
           seed={"apex": {"y": 1.2, "alpha_F": 0.2130748, "alpha_H": -0.01699858,
                          "dx": 0.10958322, "dphi": -0.68379109, "dalpha_F": 0.11426186,
                          "dalpha_H": 0.47104423}, "fix": {"y": 1.2}})
