"""sympy -> CasADi SX -> C -> shared library loaded with casadi.external, cached by content hash:
translate.py (sympy -> CasADi), dynamics.py (the KKT assembly, impact and liftoff maps, the
model's functions) and build.py (C, compiler, cache).

The functions each model library holds, and their arguments, are listed in dynamics.py.
"""
from __future__ import annotations

from .build import (DEFAULT_OPTIONS, CompiledModel, build_key, build_libraries, cache_dir,
                    compile_model, load_library, options_at_level, run_compiler,
                    source_hash)
from .dynamics import (COMMON_FUNCTIONS, MODE_FUNCTIONS, SymbolicFunctions, function_names,
                       mode_bits)
from .translate import matrix_to_casadi, to_casadi

__all__ = ["COMMON_FUNCTIONS", "DEFAULT_OPTIONS", "MODE_FUNCTIONS", "CompiledModel",
           "SymbolicFunctions", "build_key", "build_libraries", "cache_dir", "compile_model",
           "function_names", "load_library", "matrix_to_casadi", "mode_bits",
           "options_at_level", "run_compiler",
           "source_hash", "to_casadi"]
