"""sympy -> CasADi SX -> C -> shared library loaded with casadi.external, cached by content hash:
translate.py (sympy -> CasADi), dynamics.py (the KKT assembly, impact and liftoff maps, the
model's functions) and build.py (C, compiler, cache).

Every function takes the state x = (q, qd), the parameter vector p (parameters then controls, in
declaration order) and, where it matters, 0/1 thrust flags per leg s. The contact set is part of
the function: one function per set of pinned feet ("mode" bits, one per leg: dynamics_10 has
leg 1 pinned and leg 2 free), so that CasADi sees the KKT system's structure (a flight mode
needs only M's solve).

    dynamics_<mode>(x, p, s)      -> xdot = (qd, qdd)
    contact_force_<mode>(x, p, s) -> lambda (2 per leg, zero for legs not in contact)
    impact_<mode>(x, p)           -> x+ after touchdown into that contact set (impulse map 3.11)
    liftoff(x, p, m)          -> x+ after legs in mask m lift off (massless legs: held length)
    legs(x, p)                -> per leg: foot x, foot y, foot dx, foot dy, length, rate, angle
    energy(x, p, s)           -> (kinetic, gravitational, elastic)
    damping_power(x, p)       -> d(qd) . qd  (dissipated power, >= 0)

The KKT assembly and the impact map are described in dynamics.py.
"""
from __future__ import annotations

from .build import (DEFAULT_OPTIONS, CompiledModel, build_key, build_libraries, cache_dir,
                    compile_model, load_library, open_model, options_at_level, run_compiler,
                    source_hash)
from .names import COMMON_FUNCTIONS, MODE_FUNCTIONS, function_names, mode_bits

_SYMPY = {"SymbolicFunctions": "dynamics", "matrix_to_casadi": "translate",
          "to_casadi": "translate"}


def __getattr__(name):
    """The sympy-side names, imported when first used (the warm path never does)."""
    if name in _SYMPY:
        import importlib

        return getattr(importlib.import_module(f".{_SYMPY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["COMMON_FUNCTIONS", "DEFAULT_OPTIONS", "MODE_FUNCTIONS", "CompiledModel",
           "SymbolicFunctions", "build_key", "build_libraries", "cache_dir", "compile_model",
           "function_names", "load_library", "matrix_to_casadi", "mode_bits",
           "open_model", "options_at_level", "run_compiler",
           "source_hash", "to_casadi"]
