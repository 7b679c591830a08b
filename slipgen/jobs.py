"""Commands as recipes: one function and one defaults dataclass per command (solve, continue,
atlas, design). The command line (cli.py) and batch files (batch.py) only translate their input
into a recipe's arguments, so a job in a TOML file and the same command line run the same code
with the same defaults. A batch job's optional fields are the fields of its command's dataclass.

This module imports nothing heavy at load time (the CLI reads its defaults for --help).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from .errors import ModelError


class OptionError(ModelError):
    """A command option out of its range; `field` is its name in the defaults dataclass (the
    command line's --field-name, a batch job's field)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _opt(default, lo=None, hi=None, open_lo=False):
    """A field with an allowed range [lo, hi] ((lo, hi] with open_lo)."""
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "open_lo": open_lo})


class _Checked:
    """Defaults dataclasses check every field's type and range when built (so every front end
    refuses the same values, before any work)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v, t = getattr(self, f.name), str(f.type)
            if t == "bool":
                if not isinstance(v, bool):
                    raise OptionError(f.name, f"must be true or false, got {v!r}")
                continue
            if t == "str":
                if not isinstance(v, str):
                    raise OptionError(f.name, f"must be a string, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                    (t == "int" and not isinstance(v, int)):
                raise OptionError(f.name, f"must be {'an integer' if t == 'int' else 'a number'}"
                                          f", got {v!r}")
            if not math.isfinite(v):
                raise OptionError(f.name, f"must be a finite number, got {v!r}")
            lo, hi, open_lo = (f.metadata.get(k) for k in ("lo", "hi", "open_lo"))
            if lo is not None and (v <= lo if open_lo else v < lo):
                raise OptionError(f.name, f"must be {'>' if open_lo else '>='} {lo:g}, got {v!r}")
            if hi is not None and v > hi:
                raise OptionError(f.name, f"must be <= {hi:g}, got {v!r}")


@dataclasses.dataclass(frozen=True)
class SolveDefaults(_Checked):
    """`slipgen solve` / a solve job: Newton on the shooting system, then (optionally) the exact
    Floquet analysis and the event-based re-simulation check."""

    floquet: bool = True
    check: bool = True
    energetics: bool = True      # the stride's energy ledger (energetics.py)
    tol: float = 1e-9            # accuracy against the event-based re-simulation (relative)
    step: float = 0.05           # shooting mesh step, in sqrt(l_0/g) (refined to meet tol)


@dataclasses.dataclass(frozen=True)
class ContinueDefaults(_Checked):
    """`slipgen continue` / a continue job: pseudo-arclength continuation."""

    max_points: int = _opt(200, 2)
    ds: float = _opt(0.05, 0, open_lo=True)
    ds_max: float = _opt(0.5, 0, open_lo=True)
    ds_near: float = _opt(0.05, 0)   # largest step where a multiplier is within 0.1 of +-1
                                     # (ContinuationOptions.ds_near; 0: no such cap)
    switch: bool = False
    limits: bool = True
    tol: float = 1e-9            # accuracy against the event-based re-simulation (relative)
    step: float = 0.05           # shooting mesh step, in sqrt(l_0/g) (refined to meet tol)


@dataclasses.dataclass(frozen=True)
class AtlasDefaults(_Checked):
    """`slipgen atlas` / an atlas job: the in-place family over [y_min, y_max] (max_points each
    way), then branch_points per bifurcating family, to `depth` levels of switching."""

    depth: int = _opt(1, 0, 5)
    y_min: float = _opt(1.001, 0, open_lo=True)
    y_max: float = _opt(60.0, 0, open_lo=True)
    max_points: int = _opt(400, 2)
    branch_points: int = _opt(120, 2)
    ds_max: float = _opt(0.05, 0, open_lo=True)
    limits: bool = True
    tol: float = 1e-9            # accuracy against the event-based re-simulation (relative)
    step: float = 0.05           # shooting mesh step, in sqrt(l_0/g) (refined to meet tol)

    def __post_init__(self):
        super().__post_init__()
        if not self.y_min < self.y_max:
            raise OptionError("y_max", f"must exceed y_min ({self.y_min:g}), got {self.y_max:g}")


@dataclasses.dataclass(frozen=True)
class DesignDefaults(_Checked):
    """`slipgen design pantograph` / a design job: CMA-ES on the pantograph's parameters
    against a SLIP template's eigenfrequencies, the stiffness study, the gait comparison."""

    seed: int = 1
    generations: int = _opt(60, 1)
    popsize: int = _opt(100, 4)
    target_model: str = "nc_hopper"
    study: bool = True
    compare_gaits: bool = False
    swing_study: bool = False
    units: str = "thesis"        # reading of k_lin, b_lin (design.pantograph: thesis or si)


@dataclasses.dataclass(frozen=True)
class OptimizeDefaults(_Checked):
    """`slipgen optimize` / an optimize job: IPOPT on the shooting system (optimize.py)."""

    max_iter: int = _opt(500, 1)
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


def check_values(what: str, values: dict) -> dict:
    """NAME=V values (fixes, parameters, controls, states) must be finite numbers."""
    for k, v in values.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ModelError(f"{what}: value of {k!r} is not a finite number: {v!r}")
    return values


def fixable(model, free=()) -> list[str]:
    """The names a fix may hold: the apex section's states (every state but the forward
    coordinate, a translation, and the vertical rate, zero at the apex), the controls, the
    parameters a computation frees (`free`: continuation in it, optimize's --free) and the
    apex 'energy'."""
    off = {model.role("forward"), model.role("vertical_rate")}
    return ([n for n in model.state_names if n not in off] + list(model.control_names)
            + [f for f in free if f in model.param_names and f not in model.control_names]
            + ["energy"])


def check_fixes(model, fixes: dict, free=()) -> dict:
    """Fix names are fixable ones (above); values finite."""
    check_values("--fix", fixes)
    allowed = fixable(model, free)
    for k in fixes:
        if k in allowed:
            continue
        if k in model.param_names:
            raise ModelError(f"cannot fix {k!r}: a parameter of {model.name}, set with --set "
                             f"(continue in it with --from {k}=V, or free it in optimize)")
        if k in model.state_names:
            raise ModelError(f"cannot fix {k!r}: not on the apex section (the forward "
                             f"coordinate and the vertical rate are not); choose from "
                             f"{', '.join(allowed)}")
        raise ModelError(f"cannot fix {k!r} for model {model.name}: choose from "
                         f"{', '.join(allowed)}")
    return fixes


def check_params(model, values: dict) -> list[float]:
    """The parameter vector with these overrides: names known, values within their declared
    bounds, and (when anything is overridden) every body's mass and inertia positive, since a
    massless body makes the mass matrix singular."""
    check_values("parameter", values)
    p = model.param_vector(values)
    if values:
        for body, what, text, v in model.body_values(p):
            if not v > 0:
                raise ModelError(f"{what} of {body} is {v:.3g} with these parameters ({text} "
                                 "must be positive)")
    return p


# -- the recipes ------------------------------------------------------------------------------

RESIMULATION_TOL = 1e-6     # largest re-simulated periodicity residual, in units of l_0 / sqrt(g l_0)


def solve(cm, gait: str, fixes: dict | None = None, params: dict | None = None, seed=None,
          passive=None, opts: SolveDefaults = SOLVE, apex: dict | None = None,
          controls: dict | None = None):
    """A periodic orbit (from the gait's seed, an orbit `seed`, or by the two-stage transfer
    from a `passive` orbit), with its multipliers and re-simulation residual."""
    from .floquet import attach, floquet
    from .orbit import orbit_solver, solve_gait, transfer_from_passive

    if passive is not None:
        orbit, stage1 = transfer_from_passive(cm, gait, passive, fixes=fixes)
        orbit.stats["transfer_stage1"] = stage1
    else:
        orbit = solve_gait(cm, gait, fixes, params, seed, apex=apex, controls=controls,
                           step=opts.step, accuracy=opts.tol)
    solver = orbit_solver(cm, gait, step=opts.step, accuracy=opts.tol)
    if opts.floquet:
        attach(orbit, floquet(solver, orbit, "exact"))
    if opts.check:
        orbit.resimulation_residual = solver.resimulate(orbit)
        _check_resimulation(cm, orbit)
    if opts.energetics:
        from .energetics import orbit_energetics

        orbit.energetics = orbit_energetics(cm, solver.pattern, orbit)
        _check_ledger(orbit.energetics)
    return orbit


LEDGER_TOL = 1e-8    # largest energy-balance residual of a stride's ledger, of max(1, |E_start|)


def _check_ledger(e: dict) -> None:
    """A ledger whose terms do not sum to the energy change (a quadrature that missed a
    damper's work) is refused, not reported."""
    r, scale = e["balance_residual"], max(1.0, abs(e["energy_start"]))
    if not abs(r) <= LEDGER_TOL * scale:
        from .errors import SolveError

        raise SolveError(f"the orbit's energy ledger does not close: E_end - E_start minus its "
                         f"terms is {r:.3g} (tolerance {LEDGER_TOL * scale:.1g}); its damper "
                         "work is not resolved")


def _check_resimulation(cm, orbit) -> None:
    """A solved orbit that the event-based simulation does not repeat is no orbit: refused."""
    from .errors import SolveError

    sc = cm.model.scales(orbit.param_vector(cm.model))
    tol = RESIMULATION_TOL * max(sc["length"], sc["velocity"])
    if not orbit.resimulation_residual <= tol:
        raise SolveError(f"the solved orbit does not re-simulate periodic: event-based "
                         f"periodicity residual {orbit.resimulation_residual:.3g} > {tol:.3g} "
                         f"(shooting residual {orbit.residual:.3g}, "
                         f"{orbit.stats.get('iterations')} iterations)")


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
                             ds_max=opts.ds_max, ds_near=opts.ds_near or None,
                             switch=opts.switch, progress=progress,
                             limits=opts.limits, step=opts.step, accuracy=opts.tol)
    data = branches_document(cm.model.name, gait, parameter, branches)
    if command is not None:
        for br in data["branches"]:
            br["provenance"]["command"] = command
    return branches, data["branches"][0] if len(branches) == 1 else data


def atlas(cm, gait: str | None, out_dir: Path, opts: AtlasDefaults = ATLAS,
          progress: bool = False, workers: int = 1, seeds: tuple = ()) -> dict:
    """Build the gait atlas and write it (branch files, summary.json/.md, figure) to out_dir
    (each switching level's families on `workers` forked processes; a batch job runs on one,
    the batch itself being parallel); `seeds`: orbits starting families of their own."""
    from .atlas import build_atlas, write_atlas

    m = cm.model
    _check_atlas_options(Path(out_dir), {
        "model": m.name, "model_hash": m.hash, "gait": gait,
        "params": dict(zip(m.param_names, map(float, cm.params()))),
        **dataclasses.asdict(opts),
        "starts": [{"gait": o.gait, "apex": o.apex, "controls": o.controls, "params": o.params}
                   for o in seeds]})
    failures: list = []
    skipped: list = []
    entries = build_atlas(cm, gait, (opts.y_min, opts.y_max), opts.depth, opts.max_points,
                          opts.branch_points, opts.ds_max, progress=progress,
                          limits=opts.limits, out=Path(out_dir), failures=failures,
                          step=opts.step, accuracy=opts.tol, skipped=skipped,
                          workers=workers, seeds=tuple(seeds))
    return write_atlas(entries, Path(out_dir), m.name, m.role("forward_rate"),
                       m.role("vertical"), failures, skipped)


ATLAS_OPTIONS = "atlas_options.json"


def _check_atlas_options(out: Path, options: dict) -> None:
    """An atlas resumes only the run that wrote its directory: the options its families were
    computed with (model, parameters, ranges, point budgets, tolerances, starts) are recorded
    in out/ATLAS_OPTIONS, and a run with other options is refused with the differences
    (reusing those families would report them as computed with these)."""
    from .io import read_json, write_json

    rec = out / ATLAS_OPTIONS
    if rec.exists():
        old = read_json(rec)
        diff = [f"{k} {old.get(k)!r} there, {v!r} here" for k, v in options.items()
                if old.get(k) != v] if isinstance(old, dict) else ["unreadable record"]
        if diff:
            raise ModelError(f"{out} holds an atlas computed with other options "
                             f"({'; '.join(diff)[:300]}): give another --out, or the same "
                             "options to resume it")
    elif out.is_dir() and any(out.glob("*.json")):
        raise ModelError(f"{out} holds files but no {ATLAS_OPTIONS} (not an atlas of this "
                         "version, or not an atlas): give another --out")
    else:
        write_json(rec, options)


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
