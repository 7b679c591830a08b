"""The names of a model library's functions (no sympy: the warm path loads by these)."""
from __future__ import annotations

import itertools

MODE_FUNCTIONS = ("dynamics", "dfdx", "contact_force", "impact")
# compiled without their Jacobian (the shooting and the simulator differentiate the dynamics in
# their own libraries; the mesh's stiffness rates read dfdx): half the model library's code.
# Differentiating them through the library fails loudly (no derivative), never silently.
NO_JACOBIAN = ("dynamics", "dfdx")
# evaluated once per touchdown (the shooting's resets, the simulator's events): compiled without
# optimisation (build.DEFAULT_OPTIONS["event_cflags"]). With their Jacobians they are a model's
# largest code (the plastic impact through M^-1 and the contact Jacobian: 3.4 of quad_bound's
# 14 s of compiler time at -O1, 0.65 s at -O0); their run time per stride is small next to the
# RK steps', which live in their own libraries.
UNOPTIMISED = ("impact",)
COMMON_FUNCTIONS = ("liftoff", "legs", "energy", "damping_power", "damper_powers", "constants")


def mode_bits(c) -> str:
    """'10' for contact flags (1, 0): the suffix of a mode function's name."""
    return "".join("1" if float(v) > 0.5 else "0" for v in c)


def has_jacobian(name: str) -> bool:
    return name.rsplit("_", 1)[0] not in NO_JACOBIAN


def function_names(n_legs: int) -> list[str]:
    modes = ["".join(b) for b in itertools.product("01", repeat=n_legs)]
    return [f"{f}_{m}" for f in MODE_FUNCTIONS for m in modes] + list(COMMON_FUNCTIONS)


def unoptimised(name: str) -> bool:
    return name.rsplit("_", 1)[0] in UNOPTIMISED
