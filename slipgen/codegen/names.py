"""The names of a model library's functions (no sympy: the warm path loads by these)."""
from __future__ import annotations

import itertools

MODE_FUNCTIONS = ("dynamics", "dfdx", "contact_force", "impact")
# compiled without their Jacobian (the shooting and the simulator differentiate the dynamics in
# their own libraries; the mesh's stiffness rates read dfdx): half the model library's code.
# Differentiating them through the library fails loudly (no derivative), never silently.
NO_JACOBIAN = ("dynamics", "dfdx")
COMMON_FUNCTIONS = ("liftoff", "legs", "energy", "damping_power", "damper_powers", "constants")


def mode_bits(c) -> str:
    """'10' for contact flags (1, 0): the suffix of a mode function's name."""
    return "".join("1" if float(v) > 0.5 else "0" for v in c)


def has_jacobian(name: str) -> bool:
    return name.rsplit("_", 1)[0] not in NO_JACOBIAN


def function_names(n_legs: int) -> list[str]:
    modes = ["".join(b) for b in itertools.product("01", repeat=n_legs)]
    return [f"{f}_{m}" for f in MODE_FUNCTIONS for m in modes] + list(COMMON_FUNCTIONS)
