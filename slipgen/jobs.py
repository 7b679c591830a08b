"""Commands as recipes: one defaults dataclass per command, shared by the CLI and batch files.

This module imports nothing heavy at load time (the CLI reads its defaults for --help).
"""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class AtlasDefaults:
    """`slipgen atlas` / an atlas job: the in-place family over [y_min, y_max] (max_points each
    way), then branch_points per bifurcating family, to `depth` levels of switching."""

    depth: int = 1
    y_min: float = 1.001
    y_max: float = 60.0
    max_points: int = 400
    branch_points: int = 120
    ds_max: float = 0.05


ATLAS = AtlasDefaults()
