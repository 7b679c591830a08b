"""sympy -> CasADi SX -> C -> shared library loaded with casadi.external, cached by content hash:
translate.py (sympy -> CasADi), dynamics.py (the KKT assembly, impact and liftoff maps, the
model's functions) and build.py (C, compiler, cache).

The functions each model library holds, and their arguments, are listed in dynamics.py.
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
