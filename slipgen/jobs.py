"""Commands as recipes: one function and one defaults dataclass per command (solve, continue,
atlas, design). The command line (cli.py) and batch files (batch.py) only translate their input
into a recipe's arguments, so a job in a TOML file and the same command line run the same code
with the same defaults. A batch job's optional fields are the fields of its command's dataclass.

This module imports nothing heavy at load time (the CLI reads its defaults for --help).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path


@dataclasses.dataclass(frozen=True)
class SolveDefaults:
    """`slipgen solve` / a solve job: Newton on the shooting system, then (optionally) the exact
    Floquet analysis and the event-based re-simulation check."""

    floquet: bool = True
    check: bool = True
    energetics: bool = True      # the stride's energy ledger (energetics.py)
    tol: float = 1e-9            # accuracy against the event-based re-simulation (relative)
    step: float = 0.05           # shooting mesh step, in sqrt(l_0/g) (refined to meet tol)


@dataclasses.dataclass(frozen=True)
class ContinueDefaults:
    """`slipgen continue` / a continue job: pseudo-arclength continuation."""

    max_points: int = 200
    ds: float = 0.05
    ds_max: float = 0.5
    switch: bool = False
    limits: bool = True
    tol: float = 1e-9            # accuracy against the event-based re-simulation (relative)
    step: float = 0.05           # shooting mesh step, in sqrt(l_0/g) (refined to meet tol)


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
    limits: bool = True
    tol: float = 1e-9            # accuracy against the event-based re-simulation (relative)
    step: float = 0.05           # shooting mesh step, in sqrt(l_0/g) (refined to meet tol)


@dataclasses.dataclass(frozen=True)
class DesignDefaults:
    """`slipgen design pantograph` / a design job: CMA-ES on the pantograph's parameters
    against a SLIP template's eigenfrequencies, the stiffness study, the gait comparison."""

    seed: int = 1
    generations: int = 60
    popsize: int = 100
    target_model: str = "nc_hopper"
    study: bool = True
    compare_gaits: bool = False
    swing_study: bool = False
    units: str = "thesis"        # reading of k_lin, b_lin (design.pantograph: thesis or si)


@dataclasses.dataclass(frozen=True)
class OptimizeDefaults:
    """`slipgen optimize` / an optimize job: IPOPT on the shooting system (optimize.py)."""

    max_iter: int = 500
    hessian: str = "limited-memory"     # or "exact"


SOLVE, CONTINUE, ATLAS, DESIGN, OPTIMIZE = SolveDefaults(), ContinueDefaults(), \
    AtlasDefaults(), DesignDefaults(), OptimizeDefaults()
DEFAULTS = {"solve": SOLVE, "continue": CONTINUE, "atlas": ATLAS, "design": DESIGN,
            "optimize": OPTIMIZE}


def option_fields(command: str) -> dict[str, str]:
    """The optional fields of a command's job and their types ('int', 'float', 'bool', 'str')."""
    return {f.name: str(f.type) for f in dataclasses.fields(DEFAULTS[command])}


def options(command: str, values: dict):
    """The command's defaults with the given fields replaced."""
    d = DEFAULTS[command]
    return dataclasses.replace(d, **{k: v for k, v in values.items() if k in option_fields(command)})


# -- the recipes ------------------------------------------------------------------------------

def solve(cm, gait: str, fixes: dict | None = None, params: dict | None = None, seed=None,
          passive=None, opts: SolveDefaults = SOLVE):
    """A periodic orbit (from the gait's seed, an orbit `seed`, or by the two-stage transfer
    from a `passive` orbit), with its multipliers and re-simulation residual."""
    from .floquet import attach, floquet
    from .orbit import orbit_solver, solve_gait, transfer_from_passive

    if passive is not None:
        orbit, stage1 = transfer_from_passive(cm, gait, passive, fixes=fixes)
        orbit.stats["transfer_stage1"] = stage1
    else:
        orbit = solve_gait(cm, gait, fixes, params, seed, step=opts.step, accuracy=opts.tol)
    solver = orbit_solver(cm, gait, step=opts.step, accuracy=opts.tol)
    if opts.floquet:
        attach(orbit, floquet(solver, orbit, "exact"))
    if opts.check:
        orbit.resimulation_residual = solver.resimulate(orbit)
    if opts.energetics:
        from .energetics import orbit_energetics

        orbit.energetics = orbit_energetics(cm, solver.pattern, orbit)
    return orbit


def continue_(cm, gait: str, parameter: str, start: float, end: float,
              fixes: dict | None = None, params: dict | None = None, seed=None,
              opts: ContinueDefaults = CONTINUE, progress: bool = False,
              command: str | None = None):
    """(branches, result document): the family from parameter = start to end (and with
    opts.switch the branches leaving its branch points); the document is a branch file for one
    branch, else a branches file. `command` is recorded in each branch's provenance."""
    from .continuation import branches_document, continue_gait

    branches = continue_gait(cm, gait, parameter, start, end, fixes or {}, params or {},
                             seed=seed, max_points=opts.max_points, ds=opts.ds,
                             ds_max=opts.ds_max, switch=opts.switch, progress=progress,
                             limits=opts.limits, step=opts.step, accuracy=opts.tol)
    data = branches_document(cm.model.name, gait, parameter, branches)
    if command is not None:
        for br in data["branches"]:
            br["provenance"]["command"] = command
    return branches, data["branches"][0] if len(branches) == 1 else data


def atlas(cm, gait: str | None, out_dir: Path, opts: AtlasDefaults = ATLAS,
          progress: bool = False) -> dict:
    """Build the gait atlas and write it (branch files, summary.json/.md, figure) to out_dir."""
    from .atlas import build_atlas, write_atlas

    m = cm.model
    failures: list = []
    entries = build_atlas(cm, gait, (opts.y_min, opts.y_max), opts.depth, opts.max_points,
                          opts.branch_points, opts.ds_max, progress=progress,
                          limits=opts.limits, out=Path(out_dir), failures=failures,
                          step=opts.step, accuracy=opts.tol)
    return write_atlas(entries, Path(out_dir), m.name, m.role("forward_rate"),
                       m.role("vertical"), failures)


def design(out_dir: Path, opts: DesignDefaults = DESIGN, progress: bool = False) -> dict:
    """CMA-ES design of the pantograph under the chosen unit reading (and the stiffness study,
    the comparison with Table 4.3, the gait comparison, the swing-length study), written to
    out_dir; returns the design summary."""
    from .design.optimize import design as run_design
    from .design.pantograph import slip_targets
    from .design.report import stiffness_study, thesis_comparison, write_design
    from .io import write_json

    out_dir = Path(out_dir)
    targets = slip_targets(opts.target_model)
    best = run_design(targets, opts.seed, opts.popsize, opts.generations, progress=progress,
                      units=opts.units)
    study = stiffness_study(best, opts.seed, opts.generations, opts.popsize) \
        if opts.study else []
    comparison = thesis_comparison(best, opts.seed, opts.popsize, opts.generations)
    data = write_design(best, study, out_dir, comparison)
    if opts.compare_gaits:
        from .design.transfer import compare_hopping

        tr = compare_hopping(out=out_dir / "gait_transfer.png", units=opts.units)
        write_json(out_dir / "gait_transfer.json", tr)
        data["gait_transfer"] = tr
    if opts.swing_study:
        from .design.swing import swing_length_study, write_swing_study

        sw = swing_length_study(targets, opts.seed, opts.popsize, opts.generations,
                                units=opts.units)
        data["swing_study"] = write_swing_study(sw, out_dir)
    return data


def optimize(cm, gait: str, objective: str, sense: str, free: list, fix_sets: list,
             bounds: dict, constraints: list, params: dict | None = None, seed=None,
             opts: OptimizeDefaults = OPTIMIZE) -> list[dict]:
    """Optimal orbits (one per fix set, sharing the free design): orbit files with their
    "optimization" entry (optimize.optimize_gait)."""
    from .optimize import optimize_gait

    return optimize_gait(cm, gait, objective, sense, free, fix_sets, bounds, constraints,
                         params or {}, seed, opts.hessian, opts.max_iter)
