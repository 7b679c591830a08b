"""The slipgen command line (contract in DESIGN.md).

Every command takes --json (the result on stdout, nothing else there). Bad input or a failed
computation gives one line on stderr and a non-zero exit. Exit statuses: 0 success, 1 a
computation that did not succeed (a solve that did not converge, a stride that failed, a batch
job that failed), 2 bad input (checked before any work: names, values, files, output paths),
130 interrupted (Ctrl-C).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import click
import numpy as np

from .errors import ComputationFailed, ModelError, SlipgenError, SolveError
from . import jobs
from .jobs import ATLAS, CONTINUE, DESIGN

EXIT_STATUSES = ("Exit status: 0 success, 1 a computation failed (the reason on stderr), "
                 "2 bad input (checked before any work), 130 interrupted.")


def parse_pairs(values: tuple[str, ...], what: str) -> dict[str, float]:
    """'a=1,b=2' (repeatable) -> {'a': 1.0, 'b': 2.0}; names non-empty, values finite."""
    out: dict[str, float] = {}
    for chunk in values:
        for item in chunk.split(","):
            item = item.strip()
            if not item:
                continue
            if "=" not in item:
                raise ModelError(f"{what}: expected NAME=VALUE, got {item!r}")
            k, v = (a.strip() for a in item.split("=", 1))
            if not k:
                raise ModelError(f"{what}: no name before '=' in {item!r}")
            try:
                out[k] = float(v)
            except ValueError:
                raise ModelError(f"{what}: value of {k!r} is not a number: {v!r}") from None
    return jobs.check_values(what, out)


def _options(command: str, values: dict):
    """The command's options (jobs.options), a value out of range named by its flag."""
    try:
        return jobs.options(command, values)
    except jobs.OptionError as e:
        flag = {"limits": "ignore-limits", "floquet": "no-floquet", "study": "no-study"}.get(
            e.field, e.field.replace("_", "-"))
        raise ModelError(f"--{flag}: {e}") from None


def _output_path(path, flag: str, directory: bool = False, suffixes=None) -> None:
    """Refuse an output path before any work: under a file, not writable, a directory where a
    file is written (or the reverse), or a suffix no writer knows. A missing directory is
    fine (created when the result is written)."""
    if path is None:
        return
    p = Path(path)
    if suffixes is not None and p.suffix.lower().lstrip(".") not in suffixes:
        raise ModelError(f"{flag} {path}: cannot write {p.suffix or 'files without a suffix'}"
                         f" (known: {', '.join('.' + x for x in sorted(suffixes))})")
    if p.exists():
        if directory and not p.is_dir():
            raise ModelError(f"{flag} {path}: exists and is not a directory")
        if not directory and p.is_dir():
            raise ModelError(f"{flag} {path}: is a directory")
    parent = p if p.is_dir() else p.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ModelError(f"{flag} {path}: cannot write: {parent} is a file, not a directory")
    import tempfile

    try:        # results are written by temporary file and rename: try exactly that
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as e:
        raise ModelError(f"{flag} {path}: cannot write in {parent} ({e.strerror})") from None


def _figure_suffixes() -> set[str]:
    from matplotlib.backend_bases import FigureCanvasBase

    return set(FigureCanvasBase.get_supported_filetypes())


def _animation_suffixes() -> set[str]:
    from PIL import Image

    Image.init()
    return {ext.lstrip(".") for ext, fmt in Image.registered_extensions().items()
            if fmt in Image.SAVE_ALL}


def _read_orbit(path, model=None):
    """An orbit file, checked against `model` when given (Orbit.read)."""
    from .orbit import Orbit

    return Orbit.read(path, model)


def emit(data, as_json: bool, text: str | None = None) -> None:
    from .io import dumps

    if as_json:
        click.echo(dumps(data))
    elif text is not None:
        click.echo(text)


def _load(name: str, models_dir: tuple[str, ...] = ()):
    """The model for the numeric commands: its cached description when valid (no sympy)."""
    from .codegen import open_model

    return open_model(name, models_dir)


def _template(name: str, models_dir: tuple[str, ...] = ()):
    """The executed template (sympy), for the commands that derive or build."""
    from .model import load_model

    return load_model(name, models_dir)


def _compiled(model):
    from .codegen import compile_model

    return compile_model(model)


class Finite(click.ParamType):
    """A finite float (click's FLOAT takes nan and inf), optionally > 0."""

    name = "float"

    def __init__(self, positive: bool = False):
        self.positive = positive

    def convert(self, value, param, ctx):
        import math

        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.positive and not v > 0:
            self.fail(f"{value!r} is not positive", param, ctx)
        return v


FINITE, POSITIVE = Finite(), Finite(positive=True)


def _models_dirs(ctx, param, value):
    for d in value:
        if not Path(d).is_dir():
            raise click.BadParameter(f"{d}: no such directory")
    return value


json_opt = click.option("--json", "as_json", is_flag=True, help="machine-readable output")
tol_opt = click.option("--tol", default=None, type=float, metavar="TOL",
                       help="accuracy every orbit must meet against its event-based "
                            "re-simulation, relative on the section state [default: 1e-9]")
step_opt = click.option("--step", "mesh_step", default=None, type=float, metavar="H",
                        help="(experts) initial shooting mesh step in sqrt(l_0/g), refined "
                             "until --tol holds [default: 0.05]")


def mesh_fields(tol, mesh_step) -> dict:
    """--tol / --step as job fields, checked (positive, finite)."""
    out = {}
    for name, v, key in (("--tol", tol, "tol"), ("--step", mesh_step, "step")):
        if v is None:
            continue
        if not (np.isfinite(v) and v > 0):
            raise ModelError(f"{name} must be a positive number, got {v}")
        out[key] = float(v)
    return out
models_opt = click.option("--models-dir", multiple=True, type=click.Path(),
                          callback=_models_dirs,
                          help="extra directory of model files (searched first)")


@click.group(context_settings={"help_option_names": ["-h", "--help"]}, epilog=EXIT_STATUSES)
@click.version_option(package_name="slipgen")
def cli():
    """slipgen: gaits of compliant legged templates, from a Lagrangian to Floquet multipliers."""


def command(*args, **kwargs):
    """A subcommand whose --help ends with the exit statuses."""
    kwargs.setdefault("epilog", EXIT_STATUSES)
    return cli.command(*args, **kwargs)


@command()
@json_opt
@models_opt
def models(as_json, models_dir):
    """List the templates (name, dof, legs, summary, gaits); a broken file is named on stderr
    and the others are listed."""
    from .codegen import open_model
    from .modelinfo import available_models

    rows = []
    for path in available_models(models_dir).values():
        try:
            m = open_model(str(path))
        except ModelError as e:
            click.echo(f"slipgen: warning: skipped {e}", err=True)
            continue
        rows.append({"name": m.name, "dof": m.nq, "legs": m.leg_names, "summary": m.summary,
                     "gaits": list(m.gaits), "parameters": m.param_names,
                     "controls": m.control_names, "file": str(path)})
    text = "\n".join(f"{r['name']:22s} dof={r['dof']}  legs={','.join(r['legs']):5s}  "
                     f"{r['summary']}  [gaits: {', '.join(r['gaits']) or '-'}]" for r in rows)
    emit(rows, as_json, text)


@command()
@click.argument("names", nargs=-1)
@click.option("--opt", default="-O1", show_default=True,
              help="compiler optimisation flag of the phase flows (the model library and its "
                   "impact maps are built at -O0: called a few times per point)")
@json_opt
@models_opt
def generate(names, opt, as_json, models_dir):
    """Derive, emit and compile models (all when none are named), and the phase flows and
    shooting steps of their gaits (so a later solve compiles nothing); cached by content hash."""
    from .codegen import CompiledModel, options_at_level
    from .modelinfo import available_models

    names = names or tuple(available_models(models_dir))
    models = [_template(name, models_dir) for name in names]
    out = []
    for m in models:
        cm = CompiledModel(m, options_at_level(opt))
        gaits = {}
        for gait in m.gaits:      # solving the seed builds every library a solve uses
            try:
                jobs.solve(cm, gait)
                gaits[gait] = "ready"
            except SlipgenError as e:
                gaits[gait] = f"seed does not solve: {e}"
        out.append({"model": m.name, "library": str(cm.library), "built": cm.built,
                    "timings_s": cm.timings, "key": cm.key, "gaits": gaits})
    text = "\n".join(f"{r['model']:22s} {'built' if r['built'] else 'cached'}  {r['library']}  "
                     + " ".join(f"{k}={v:.2f}s" for k, v in r["timings_s"].items()) for r in out)
    emit(out, as_json, text)


@command()
@click.argument("name")
@click.option("--latex", is_flag=True, help="print LaTeX instead of plain text")
@json_opt
@models_opt
def show(name, latex, as_json, models_dir):
    """Print M, b, dUe/dq, d, J and Jd*qd per leg, and the energies."""
    import sympy as sp

    from .mechanics import Mechanics

    m = _template(name, models_dir)
    me = Mechanics(m)
    fmt = sp.latex if latex else sp.sstr
    terms = {"M": me.M, "b": me.b, "dUe_dq": me.dUe, "d": me.damping,
             "T": me.kinetic, "U_g": me.gravitational, "U_e": me.elastic}
    for t in me.legs:
        terms[f"J_{t.leg.name}"] = t.J
        terms[f"Jdqd_{t.leg.name}"] = t.Jdqd
        if t.flight_rows is not None:
            terms[f"flight_rows_{t.leg.name}"] = t.flight_rows
            terms[f"flight_rhs_{t.leg.name}"] = t.flight_rhs
    import shutil

    def tidy(e):
        """sin^2 + cos^2 = 1 and the like (trigsimp), entry by entry where it is cheap."""
        if isinstance(e, sp.MatrixBase):
            return e.applyfunc(tidy)
        return sp.trigsimp(e) if sp.count_ops(e) < 150 else e

    terms = {k: tidy(v) for k, v in terms.items()}
    width = shutil.get_terminal_size((80, 24)).columns
    data = {"model": m.name, "q": [str(s) for s in m.q], "terms": {k: fmt(v) for k, v in
                                                                    terms.items()}}
    lines = [f"model {m.name}: q = ({', '.join(data['q'])})"]
    for k, v in data["terms"].items():
        lines.append(f"\n{k} =\n{v}" if latex else
                     f"\n{k} =\n{sp.pretty(terms[k], use_unicode=False, num_columns=width)}")
    emit(data, as_json, "\n".join(lines))


def _pattern(m, gait):
    from .hybrid import pattern_for
    from .orbit import gait_pattern

    if gait:
        return gait_pattern(m, gait)
    if m.gaits:
        return gait_pattern(m, next(iter(m.gaits)))
    return pattern_for(m, "hop")


@command()
@click.argument("name")
@click.option("--apex", multiple=True, help="apex state, e.g. y=1.3,l=1.0 (others 0, lengths l_0)")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. k_l=12")
@click.option("--control", multiple=True, help="controls, e.g. l_thrust=0.2")
@click.option("--gait", default=None, help="event pattern of this gait (default: the first)")
@click.option("--orbit", "orbit_file", type=click.Path(),
              help="start from this orbit file's apex state, parameters and gait")
@click.option("--strides", default=1, show_default=True, type=click.IntRange(1, 10000))
@click.option("--tol", default=1e-12, show_default=True, type=POSITIVE,
              help="integrator tolerance")
@click.option("--plot", type=click.Path(), help="energy and state figure (PNG/PDF)")
@click.option("--animate", type=click.Path(), help="stick-figure animation (GIF)")
@json_opt
@models_opt
def simulate(name, apex, set_, control, gait, orbit_file, strides, tol, plot, animate, as_json,
             models_dir):
    """Simulate strides from an apex state with event detection. A stride that fails is
    reported after the strides before it (exit 1)."""
    from .orbit import apex_state
    from .simulate import Simulator, StridesFailed, mirrored, simulate_strides, stride_label

    _output_path(plot, "--plot", suffixes=_figure_suffixes() if plot else None)
    _output_path(animate, "--animate", suffixes=_animation_suffixes() if animate else None)
    m = _load(name, models_dir)
    params = parse_pairs(set_, "--set")
    controls = parse_pairs(control, "--control")
    start = parse_pairs(apex, "--apex")
    if orbit_file:
        orb = _read_orbit(orbit_file, m)
        params = {**orb.params, **params}
        controls = {**orb.controls, **controls}
        start = {**orb.apex, **start}
        gait = gait or orb.gait
    for k in controls:
        if k not in m.control_names:
            raise ModelError(f"unknown control {k!r}; controls of {m.name}: "
                             f"{', '.join(m.control_names) or 'none'}")
    for k in params:
        if k in m.control_names:
            raise ModelError(f"{k} is a control: use --control")
    pattern = _pattern(m, gait)
    p = np.array(jobs.check_params(m, {**params, **controls}), float)
    x0 = apex_state(m, start, p)
    cm = _compiled(m)
    if pattern.section_contact:      # a foot in stance at the apex: on the ground, at rest
        from .orbit import orbit_solver

        x0 = orbit_solver(cm, pattern.spec).consistent_start(x0, p)
    failure = None
    try:
        result = simulate_strides(cm, pattern, x0, p, strides, tol)
    except StridesFailed as e:
        if e.at_start:
            raise ModelError(str(e)) from None      # the given start state is invalid
        result, failure = e.strides, e
    sims = [Simulator(cm, pattern, tol)]
    if pattern.symmetry == "swap":
        sims.append(Simulator(cm, mirrored(pattern), tol))
    names = m.state_names
    out = {"model": m.name, "model_hash": m.hash, "pattern": pattern.name,
           "params": dict(zip(m.param_names, p.tolist())),
           "controls": {c: float(p[m.param_names.index(c)]) for c in m.control_names},
           "apex": dict(zip(m.state_names, x0.tolist())), "strides": []}
    for st in result:
        out["strides"].append({
            "events": [{"name": e.name, "time": e.time, "state": dict(zip(names, e.state.tolist())),
                        "state_after": dict(zip(names, e.state_after.tolist()))}
                       for e in st.events],
            "apex_end": dict(zip(names, st.end.tolist())),
            "period": st.period, "energy": st.energy})
    if failure is not None:
        out["failure"] = str(failure)
        plot = animate = None          # no figure of an incomplete run
    if plot or animate:     # the same strides with dense samples (steps <= period / 300)
        dense = simulate_strides(cm, pattern, x0, p, strides, tol,
                                 max_step=result[0].period / 300)
        pairs = [(st, sims[i % len(sims)]) for i, st in enumerate(dense)]
    if plot:
        from .plot import plot_strides

        plot_strides(cm, pairs, p, plot)
        out["plot"] = plot
    if animate:
        from .plot import animate_strides

        animate_strides(cm, pairs, p, animate)
        out["animation"] = animate
    lines = []
    for i, s in enumerate(out["strides"]):
        ev = ", ".join(f"{e['name']}@{e['time']:.4f}" for e in s["events"])
        en = s["energy"]
        lines.append(f"{stride_label(i, pattern.symmetry == 'swap')}: {ev}\n  apex_end: " +
                     " ".join(f"{k}={v:.6g}" for k, v in s["apex_end"].items()) +
                     f"\n  energy {en['start']:.6g} -> {en['end']:.6g}  (lost: touchdown "
                     f"{en['touchdown_loss']:.3g}, dampers {en['dissipated']:.3g}; put in: "
                     f"thrust {en['thrust_input']:.3g}, liftoff {en['liftoff_input']:.3g}; "
                     f"balance residual {en['balance_residual']:.2g})")
    emit(out, as_json, "\n".join(lines) if lines else None)
    if failure is not None:
        raise ComputationFailed(str(failure))


@command()
@click.argument("name")
@click.option("--gait", required=True)
@click.option("--fix", multiple=True, help="select the orbit: a section state, control or energy")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. b_l=0.5")
@click.option("--seed", "seed_file", type=click.Path(),
              help="start from an orbit file, simulate --json output or {apex, controls}")
@click.option("--apex", multiple=True, help="start from this apex state, e.g. y=1.5,dx=1")
@click.option("--control", multiple=True, help="controls of the starting state, e.g. l_thrust=0.2")
@click.option("--from-passive", "passive_file", type=click.Path(),
              help="two-stage transfer from a passive gait's orbit file (thesis 3.5.1)")
@click.option("--out", type=click.Path(), help="write the orbit file here")
@click.option("--no-floquet", is_flag=True, help="skip the exact Floquet analysis")
@click.option("--check/--no-check", default=True, show_default=True,
              help="re-simulate the orbit event-based and report the periodicity residual")
@click.option("--energetics/--no-energetics", default=True, show_default=True,
              help="the stride's energy ledger (control work, losses, cost of transport)")
@tol_opt
@step_opt
@json_opt
@models_opt
def solve(name, gait, fix, set_, seed_file, apex, control, passive_file, out, no_floquet, check,
          energetics, tol, mesh_step, as_json, models_dir):
    """Solve for a periodic orbit of a gait (multiple shooting, exact Newton)."""
    from .floquet import stability_lines
    from .io import read_json, write_json
    from .orbit import apex_state, gait_pattern, seed_document

    _output_path(out, "--out")
    m = _load(name, models_dir)
    gait_pattern(m, gait)
    fixes = parse_pairs(fix, "--fix") or None
    params = parse_pairs(set_, "--set")
    jobs.check_fixes(m, fixes or {})
    jobs.check_params(m, params)
    for k in params:
        if k in m.control_names:
            raise ModelError(f"{k} is a control: use --control")
    start = parse_pairs(apex, "--apex") or None
    controls = parse_pairs(control, "--control") or None
    for k in controls or {}:
        if k not in m.control_names:
            raise ModelError(f"unknown control {k!r}; controls of {m.name}: "
                             f"{', '.join(m.control_names) or 'none'}")
    if sum(x is not None for x in (seed_file, start, passive_file)) > 1:
        raise ModelError("give one of --seed, --apex, --from-passive")
    seed = None
    if seed_file:
        seed, s_apex, s_ctrl = seed_document(read_json(seed_file), m)
        if seed is not None and seed.model != m.name:
            raise ModelError(f"seed orbit is of model {seed.model}, not {m.name}")
        if seed is None:
            start, controls = s_apex, {**s_ctrl, **(controls or {})}
    if start is not None:
        apex_state(m, start, np.array(m.param_vector({}), float))   # names checked
    passive = _read_orbit(passive_file) if passive_file else None
    opts = _options("solve", {"floquet": not no_floquet, "check": check,
                              "energetics": energetics, **mesh_fields(tol, mesh_step)})
    cm = _compiled(m)
    orbit = jobs.solve(cm, gait, fixes, params, seed, passive, opts, apex=start,
                       controls=controls)
    if out:
        write_json(out, orbit.to_dict())
    d = orbit.to_dict()
    if seed is not None and seed.gait != gait:
        click.echo(f"slipgen: warning: the seed is an orbit of gait {seed.gait}, solved here as "
                   f"{gait}", err=True)
    held = "" if fixes else "\n  held (no --fix given): " + " ".join(
        f"{k}={v:.8g}" for k, v in orbit.fixes.items())
    coarse = orbit.stats.get("iterations_before_refinement")
    text = (f"{m.name} {gait}: converged in {orbit.stats['iterations']} Newton iterations "
            + (f"(after {coarse} on coarser meshes) " if coarse else "")
            + f"({orbit.stats['time_s'] * 1e3:.1f} ms), residual {orbit.residual:.2g}{held}"
            "\n  apex: " +
            " ".join(f"{k}={v:.8g}" for k, v in orbit.apex.items()) +
            "\n  controls: " + (" ".join(f"{k}={v:.8g}" for k, v in orbit.controls.items()) or "-")
            + f"\n  period {orbit.period:.8g}, energy {orbit.energy:.8g}")
    if orbit.multipliers is not None:
        text += "".join("\n  " + line for line in stability_lines(
            orbit.multipliers, orbit.multiplier_labels, orbit.multiplier_symmetry, orbit.stable,
            orbit.floquet_note or "", orbit.full_stride_multipliers))
    if orbit.resimulation_residual is not None:
        text += f"\n  re-simulated periodicity residual {orbit.resimulation_residual:.2g}"
    if orbit.energetics is not None:
        from .energetics import format_energetics

        text += "\n" + format_energetics(orbit.energetics)
    if out:
        text += f"\n  wrote {out}"
    emit(d, as_json, text)


@command("seed")
@click.argument("name")
@click.option("--gait", required=True, help="a shipped gait or an event list 'events:...'")
@click.option("--fix", multiple=True, help="select the orbit, e.g. y=1.5 (section states, controls)")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. b_l=0.5")
@click.option("--range", "range_", multiple=True,
              help="search interval of an unknown, e.g. dx=0.5:2 (repeatable)")
@click.option("--samples", default=64, show_default=True, type=click.IntRange(1, 100000),
              help="apex states sampled (scrambled Sobol)")
@click.option("--max-orbits", default=10, show_default=True, type=click.IntRange(1, 1000))
@click.option("--random-seed", default=0, show_default=True, type=int)
@click.option("--out", type=click.Path(), help="directory for the orbit files found")
@json_opt
@models_opt
def seed_cmd(name, gait, fix, set_, range_, samples, max_orbits, random_seed, out, as_json,
             models_dir):
    """Find periodic orbits of a gait from sampled apex states (no seed needed)."""
    from .floquet import attach, floquet
    from .io import format_multipliers, write_json
    from .orbit import gait_pattern, orbit_solver
    from .seeds import seed_search

    _output_path(out, "--out", directory=True)
    m = _load(name, models_dir)
    gait_pattern(m, gait)
    fixes = parse_pairs(fix, "--fix")
    params = parse_pairs(set_, "--set")
    jobs.check_fixes(m, fixes)
    jobs.check_params(m, params)
    ranges = {}
    for r in range_:
        k, _, v = r.partition("=")
        a, _, b = v.partition(":")
        try:
            ranges[k.strip()] = (float(a), float(b))
        except ValueError:
            raise ModelError(f"--range: expected NAME=LO:HI, got {r!r}") from None
        if not ranges[k.strip()][0] < ranges[k.strip()][1]:
            raise ModelError(f"--range {r}: empty interval")
    cm = _compiled(m)
    found, stats = seed_search(cm, gait, fixes, params, samples, ranges, random_seed, max_orbits)
    solver = orbit_solver(cm, gait)
    rows, lines = [], []
    for i, f in enumerate(found):
        o = f.orbit
        attach(o, floquet(solver, o, "exact"))
        o.resimulation_residual = solver.resimulate(o)
        row = {"apex": o.apex, "controls": o.controls, "period": o.period,
               "residual": o.residual, "resimulation_residual": o.resimulation_residual,
               "multipliers": o.multipliers, "multiplier_labels": o.multiplier_labels,
               "stable": o.stable, "sample": f.start}
        if out:
            path = Path(out) / f"{m.name}_{i + 1}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_json(path, o.to_dict())
            row["file"] = str(path)
        rows.append(row)
        apex = " ".join(f"{k}={v:.6g}" for k, v in o.apex.items() if abs(v) > 0 or k in fixes)
        ctrl = " ".join(f"{k}={v:.6g}" for k, v in o.controls.items())
        lines.append(f"orbit {i + 1}: {apex} {ctrl}\n  period {o.period:.6g}, re-simulated "
                     f"periodicity residual {o.resimulation_residual:.2g}\n  multipliers: "
                     f"{format_multipliers(o.multipliers, o.multiplier_labels)} "
                     f"({'stable' if o.stable else 'unstable'})"
                     + (f"\n  wrote {row['file']}" if out else ""))
    head = (f"{m.name} {gait}: {len(found)} distinct orbit(s) from {stats['samples']} samples "
            f"({stats['completed']} completed the pattern, {stats['refined']} refined on the "
            f"stride map, {stats['solved']} solved); searched {', '.join(stats['names'])}"
            + (f"\n  closest refinement: stride-map residual {stats['best_refined']:.3g}"
               if not found and "best_refined" in stats else "")
            + "".join(f"\n  refused {n}x, e.g. {first}" for n, first in stats["refused"].values()))
    emit({"model": m.name, "gait": gait, "fixes": fixes, "stats": stats, "orbits": rows},
         as_json, "\n".join([head] + lines))
    if not found:
        raise SolveError(f"no periodic orbit of {gait} found from {stats['samples']} samples "
                         "(widen --range or raise --samples)")


@command("floquet")
@click.argument("orbit_file", type=click.Path())
@click.option("--method", type=click.Choice(["exact", "fd"]), default="exact", show_default=True)
@click.option("--step", default=1e-5, show_default=True, type=POSITIVE,
              help="finite-difference step (the error V-curve has its minimum near 1e-5)")
@json_opt
@models_opt
def floquet_cmd(orbit_file, method, step, as_json, models_dir):
    """Monodromy matrix and Floquet multipliers of an orbit's stride map."""
    from .floquet import floquet, stability_lines
    from .orbit import orbit_solver

    orbit = _read_orbit(orbit_file)
    m = _load(orbit.model, models_dir)
    orbit.check(m, orbit_file)
    if orbit.model_hash != m.hash:
        click.echo(f"slipgen: warning: {orbit_file} was solved with another version of model "
                   f"{m.name}", err=True)
    cm = _compiled(m)
    solver = orbit_solver(cm, orbit.gait)
    solver.check_solution(orbit, orbit_file)      # unknowns and mesh agree, and solve it
    fl = floquet(solver, orbit, method, step)
    d = fl.to_dict()
    d.update(model=m.name, gait=orbit.gait)
    text = f"{m.name} {orbit.gait} ({method}, {fl.time * 1e3:.1f} ms):" + "".join(
        "\n  " + line for line in stability_lines(d["multipliers"], fl.labels, fl.symmetry,
                                                   fl.stable, fl.note,
                                                   d.get("full_stride_multipliers")))
    emit(d, as_json, text)


@command("continue")
@click.argument("name")
@click.option("--gait", required=True)
@click.option("--from", "from_", required=True, help="start, e.g. y=1.1 (the quantity followed)")
@click.option("--to", "to", required=True, help="end, e.g. y=8.78 (same name as --from)")
@click.option("--fix", multiple=True, help="further fixes (when continuing in a parameter)")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. b_l=0.5")
@click.option("--seed", "seed_file", type=click.Path(), help="start near this orbit file")
@click.option("--max-points", default=CONTINUE.max_points, show_default=True,
              type=click.IntRange(2, 100000))
@click.option("--ds", default=CONTINUE.ds, show_default=True, type=FINITE, help="initial step")
@click.option("--ds-max", default=CONTINUE.ds_max, show_default=True, type=FINITE)
@click.option("--ds-near", default=CONTINUE.ds_near, show_default=True, type=FINITE,
              help="largest step where a non-trivial multiplier lies within 0.1 of +1 or -1, "
                   "so that a crossing and its return are not stepped over (0: no cap)")
@click.option("--switch/--no-switch", default=CONTINUE.switch, show_default=True,
              help="also follow the branches leaving each branch point")
@click.option("--out", type=click.Path(), help="branch file (JSON)")
@click.option("--plot", type=click.Path(), help="figure of the branch(es)")
@click.option("--quiet", is_flag=True, help="no progress bar")
@click.option("--ignore-limits", is_flag=True,
              help="do not stop at physical limits (negative contact force, ...)")
@tol_opt
@step_opt
@json_opt
@models_opt
def continue_cmd(name, gait, from_, to, fix, set_, seed_file, max_points, ds, ds_max, ds_near,
                 switch, out, plot, quiet, ignore_limits, tol, mesh_step, as_json, models_dir):
    """Follow a gait family by pseudo-arclength continuation; locate its special points."""
    from .io import write_json
    from .orbit import gait_pattern

    _output_path(out, "--out")
    _output_path(plot, "--plot", suffixes=_figure_suffixes() if plot else None)
    m = _load(name, models_dir)
    gait_pattern(m, gait)
    a, b = parse_pairs((from_,), "--from"), parse_pairs((to,), "--to")
    if len(a) != 1 or len(b) != 1 or set(a) != set(b):
        raise ModelError("--from and --to take one NAME=V each, with the same NAME")
    (param, v0), = a.items()
    v1 = b[param]
    fixes, params = parse_pairs(fix, "--fix"), parse_pairs(set_, "--set")
    if param in fixes:
        raise ModelError(f"--fix {param}: {param} is the quantity continued (--from/--to); it "
                         f"cannot also be fixed")
    jobs.check_fixes(m, {param: v0}, free=(param,))
    jobs.check_fixes(m, fixes)
    jobs.check_params(m, params)
    seed = _read_orbit(seed_file, m) if seed_file else None
    opts = _options("continue", {"max_points": max_points, "ds": ds, "ds_max": ds_max,
                                 "ds_near": ds_near, "switch": switch, "limits": not ignore_limits,
                                 **mesh_fields(tol, mesh_step)})
    cm = _compiled(m)
    command = "slipgen continue " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""
    branches, data = jobs.continue_(cm, gait, param, v0, v1, fixes, params, seed, opts,
                                    progress=not (quiet or as_json), command=command)
    if out:
        write_json(out, data)
    if plot:
        from .plot import plot_branches

        plot_branches(branches, plot, f"{m.name} {gait}: continuation in {param}",
                      m.role("forward_rate"), m.role("vertical"))
    lines = []
    for br in branches:
        q = br.parameter
        vals = br.values(q)
        fam = br.provenance.get("family")
        name = fam if fam and fam != br.gait else br.gait
        lines.append(f"{br.model} {name} [{br.provenance.get('label') or 'main'}]: "
                     f"{len(br.points)} points, {q} from {vals[0]:.6g} to {vals[-1]:.6g} "
                     f"({br.stats['time_s']:.2f} s); stopped: {br.stop_reason}")
        for sp in br.special_points:
            lines.append(f"  {sp['type']:13s} at {q} = {sp['value']:.8g}  "
                         + " ".join(f"{k}={v:.6g}" for k, v in sp["controls"].items()))
    if out:
        lines.append(f"wrote {out}")
    emit(data, as_json, "\n".join(lines))


@command()
@click.argument("name")
@click.option("--gait", default=None, help="the in-place gait to start from (default HP or RP)")
@click.option("--start", "start_files", multiple=True, type=click.Path(),
              help="an orbit file (e.g. from `slipgen seed`) whose family starts the atlas "
              "too, continued in the forward speed (repeatable)")
@click.option("--out", "out_dir", default="atlas", show_default=True, type=click.Path())
@click.option("--depth", default=ATLAS.depth, show_default=True, type=click.IntRange(0, 5),
              help="levels of branch switching")
@click.option("--y-min", default=ATLAS.y_min, show_default=True, type=FINITE)
@click.option("--y-max", default=ATLAS.y_max, show_default=True, type=FINITE)
@click.option("--max-points", default=ATLAS.max_points, show_default=True,
              type=click.IntRange(2, 100000), help="points of the in-place family (each direction)")
@click.option("--branch-points", default=ATLAS.branch_points, show_default=True,
              type=click.IntRange(2, 100000), help="points of each bifurcating branch")
@click.option("--ds-max", default=ATLAS.ds_max, show_default=True, type=FINITE)
@click.option("--ignore-limits", is_flag=True,
              help="do not stop at physical limits (negative contact force, ...)")
@click.option("--workers", default=None, type=click.IntRange(1, 64),
              help="processes computing one switching level's families at once "
                   "[default: the machine's cores, at most 4]")
@tol_opt
@step_opt
@json_opt
@models_opt
def atlas(name, gait, start_files, out_dir, depth, y_min, y_max, max_points, branch_points,
          ds_max, ignore_limits, workers, tol, mesh_step, as_json, models_dir):
    """A gait family and every family bifurcating from it, classified and named."""
    _output_path(out_dir, "--out", directory=True)
    m = _load(name, models_dir)
    seeds = [_read_orbit(f, m) for f in start_files]
    if m.role("forward_rate") is None and seeds:
        raise ModelError(f"--start: model {m.name} has no forward speed to continue in")
    if gait is not None and gait not in m.gaits:
        raise ModelError(f"unknown gait {gait!r} for model {m.name}; known: "
                         f"{', '.join(m.gaits)}")
    opts = _options("atlas", {"depth": depth, "y_min": y_min, "y_max": y_max,
                              "max_points": max_points, "branch_points": branch_points,
                              "ds_max": ds_max, "limits": not ignore_limits,
                              **mesh_fields(tol, mesh_step)})
    cm = _compiled(m)
    workers = workers or min(4, os.cpu_count() or 1)
    info = jobs.atlas(cm, gait, Path(out_dir), opts, progress=not as_json, workers=workers,
                      seeds=seeds)
    text = (Path(out_dir) / "summary.md").read_text() + f"\nwrote {out_dir}/"
    emit(info, as_json, text)


@command()
@click.argument("name")
@click.option("--gait", required=True)
@click.option("--minimize", "minimize", default=None, metavar="QUANTITY",
              help="quantity to minimise (e.g. cost_of_transport)")
@click.option("--maximize", "maximize", default=None, metavar="QUANTITY",
              help="quantity to maximise (e.g. dx)")
@click.option("--free", multiple=True, help="design parameters, e.g. k_l,b_l (controls are "
              "always free)")
@click.option("--fix", multiple=True, help="as solve's --fix (a section state, control, free "
              "parameter or energy); a list of values, a;b;c, gives one orbit each")
@click.option("--bound", multiple=True, help="bounds of free names, e.g. k_l=5:20 (default: "
              "the declared bounds)")
@click.option("--constraint", multiple=True, help="e.g. l_thrust<=0.5 or "
              "peak_contact_force<=3")
@click.option("--set", "set_", multiple=True, help="fixed parameters, e.g. b_l=0.5")
@click.option("--seed", "seed_file", type=click.Path(), help="start near this orbit file")
@click.option("--hessian", type=click.Choice(["limited-memory", "exact"]),
              default="limited-memory", show_default=True)
@click.option("--max-iter", default=500, show_default=True, type=click.IntRange(1, 100000))
@click.option("--out", type=click.Path(), help="orbit file of the optimum (with multipliers)")
@json_opt
@models_opt
def optimize(name, gait, minimize, maximize, free, fix, bound, constraint, set_, seed_file,
             hessian, max_iter, out, as_json, models_dir):
    """Optimal gait or design: IPOPT on the shooting system with physical constraints."""
    from .io import write_json
    from .optimize import parse_bounds, parse_constraint

    if (minimize is None) == (maximize is None):
        raise ModelError("give exactly one of --minimize QUANTITY or --maximize QUANTITY")
    _output_path(out, "--out")
    m = _load(name, models_dir)
    objective, sense = (minimize, "minimize") if minimize else (maximize, "maximize")
    free_names = [f.strip() for chunk in free for f in chunk.split(",") if f.strip()]
    fix_sets = _fix_sets(fix)
    bounds = parse_bounds(bound)
    constraints = [parse_constraint(c) for c in constraint]
    params = parse_pairs(set_, "--set")
    jobs.check_params(m, params)
    seed = _read_orbit(seed_file, m) if seed_file else None
    opts = _options("optimize", {"hessian": hessian, "max_iter": max_iter})
    cm = _compiled(m)
    results = jobs.optimize(cm, gait, objective, sense, free_names, fix_sets, bounds,
                            constraints, params, seed, opts)
    data = results[0] if len(results) == 1 else {"schema": "slipgen.optimum/1",
                                                 "orbits": results}
    if out:
        write_json(out, data)
    opt = results[0]["optimization"]
    lines = [f"{m.name} {gait}: {sense} {objective} = {opt['program_value']:.10g} "
             f"({opt['status']}, {opt['iterations']} IPOPT iterations, "
             f"{opt['time_s'] * 1e3:.0f} ms, {opt['stride_evaluations']} stride evaluations, "
             f"{opt['hessian']} Hessian)",
             f"  KKT residual {opt['kkt_residual']:.2g} (stationarity "
             f"{opt['stationarity']:.2g}, infeasibility {opt['primal_infeasibility']:.2g}, "
             f"complementarity {opt['complementarity']:.2g})"]
    if opt["free"]:
        lines.append("  free: " + " ".join(f"{k}={v:.10g}" for k, v in opt["free"].items()))
    for r in results:
        o = r["optimization"]
        lines.append(f"  orbit " + " ".join(f"{k}={v:.6g}" for k, v in o["fixes"].items()) +
                     f": {objective} {o['value']:.10g}; controls " +
                     " ".join(f"{k}={v:.8g}" for k, v in r["controls"].items()) +
                     f"; apex y={r['apex'].get('y', float('nan')):.6g}"
                     f" dx={r['apex'].get('dx', float('nan')):.6g}")
        for b, info in o["bounds"].items():
            if info["active"]:
                lines.append(f"    bound on {b} active at {info['value']:.6g} (multiplier "
                             f"{info['multiplier']:.3g})")
        for c in o["multipliers"]["user"]:
            if c["active"]:
                lines.append(f"    constraint {c['constraint']} active (multiplier "
                             f"{c['multiplier']:.3g})")
        act = o["multipliers"]["path_active"]
        if act:
            lines.append(f"    {len(act)} physical conditions active, e.g. "
                         f"{act[0]['condition']} (multiplier {act[0]['multiplier']:.3g})")
        if r.get("multipliers") is not None:
            from .io import format_multipliers

            lines.append("    multipliers: " + format_multipliers(r["multipliers"],
                                                                 r["multiplier_labels"]) +
                         f" ({'stable' if r['stable'] else 'unstable'})")
        if r.get("energetics"):
            from .energetics import format_energetics

            lines.append(format_energetics(r["energetics"]).replace("\n", "\n  "))
    if out:
        lines.append(f"  wrote {out}")
    emit(data, as_json, "\n".join(lines))


def _fix_sets(fix: tuple[str, ...]) -> list[dict[str, float]]:
    """--fix y=1.5 --fix dx=1;2;3 -> one fix set per listed value (one list at most)."""
    base: dict[str, float] = {}
    listed = None
    for chunk in fix:
        for item in chunk.split(","):
            if ";" in item:
                if listed is not None:
                    raise ModelError("--fix: only one quantity may take a list of values")
                k, _, vals = item.partition("=")
                listed = (k.strip(), [parse_pairs((f"{k}={v}",), "--fix")[k.strip()]
                                      for v in vals.split(";") if v.strip()])
            elif item.strip():
                base.update(parse_pairs((item,), "--fix"))
    if listed is None:
        return [base]
    k, vals = listed
    return [{**base, k: v} for v in vals]


@command()
@click.argument("leg", type=click.Choice(["pantograph"]))
@click.option("--evaluate", "evaluate_file", type=click.Path(),
              help="evaluate this parameter set or design.json instead of optimising")
@click.option("--units", type=click.Choice(["thesis", "si"]), default=None,
              help="reading of k_lin, b_lin: thesis (N/m, kg/s at l_tot; frequencies in "
                   "sqrt(g/l_tot)) or si (N m/rad; sqrt(g/l_0)) [default: the file's, else thesis]")
@click.option("--out", "out_dir", default="design", show_default=True, type=click.Path())
@click.option("--seed", default=DESIGN.seed, show_default=True, type=int)
@click.option("--generations", default=DESIGN.generations, show_default=True,
              type=click.IntRange(1, 10000))
@click.option("--popsize", default=DESIGN.popsize, show_default=True,
              type=click.IntRange(4, 10000))
@click.option("--target-model", default=DESIGN.target_model, show_default=True,
              help="SLIP template whose eigenfrequencies are the targets")
@click.option("--no-study", is_flag=True, help="skip the stiffness study (Figs. 4.3-4.5)")
@click.option("--compare-gaits", is_flag=True,
              help="also compare the pantograph's HP family with a matched nc_hopper")
@click.option("--swing-study", is_flag=True,
              help="also answer thesis 6.1.2: the least k_lin reaching the targets when the "
                   "leg shortens during swing")
@json_opt
def design(leg, evaluate_file, units, out_dir, seed, generations, popsize, target_model,
           no_study, compare_gaits, swing_study, as_json):
    """Design the pantograph leg by CMA-ES, or evaluate a parameter set."""
    from .design.pantograph import DEFAULT_UNITS
    from .design.report import evaluate_file as evaluate
    from .io import read_json

    if evaluate_file:
        d = evaluate(read_json(evaluate_file), units)
        fr, fd = d["frequencies_rad_s"], d["frequencies_dimensionless"]
        text = f"units: {d['unit_convention']}\n" + "\n".join(
            f"{k:13s} {fr[k]:10.4g} rad/s  {fd[k]:8.4g} [{d['frequency_unit']}]"
            for k in fr) + f"\ndamping ratio (swing angle) " \
            f"{d['damping_ratio_swing_alpha']:.4g}; decoupling {d['decoupling']:.2e}"
        emit(d, as_json, text)
        return
    _output_path(out_dir, "--out", directory=True)
    opts = _options("design", {"seed": seed, "generations": generations, "popsize": popsize,
                               "target_model": target_model, "study": not no_study,
                               "compare_gaits": compare_gaits, "swing_study": swing_study,
                               "units": units or DEFAULT_UNITS})
    data = jobs.design(Path(out_dir), opts, progress=not as_json)
    text = (Path(out_dir) / "design.md").read_text()
    if compare_gaits:
        tr = data["gait_transfer"]
        text += (f"\nHP of the pantograph vs a matched nc_hopper: largest thrust difference "
                 f"{tr.get('max_thrust_difference', float('nan')):.3g} l_0 over the common "
                 f"height range (gait_transfer.png)")
    if swing_study:
        text += "\n" + data["swing_study"]["summary"]
    text += f"\nwrote {out_dir}/"
    emit(data, as_json, text)


@command()
@click.argument("jobs_file", type=click.Path())
@click.option("--workers", type=click.IntRange(1, 1024), default=None,
              help="local worker processes (default: the number of cores)")
@click.option("--scheduler", default=None, help="address of a dask.distributed scheduler")
@click.option("--out", "out_dir", default="batch", show_default=True, type=click.Path())
@json_opt
def batch(jobs_file, workers, scheduler, out_dir, as_json):
    """Run a TOML file of jobs; rerunning resumes (finished jobs are skipped)."""
    from .batch import load_jobs, run_batch

    _output_path(out_dir, "--out", directory=True)
    jobs = load_jobs(jobs_file)
    summary = run_batch(jobs, Path(out_dir), workers, scheduler, progress=not as_json)
    c = summary["counts"]
    rows = [f"{r['index']:4d}  {r['status']:8s} {(r.get('time_s') or 0):8.2f} s  {r['job']}"
            + (f"\n        {r['error']}" if r.get("error") else "")
            + ("  (done earlier)" if r.get("skipped") else "") for r in summary["jobs"]]
    text = "\n".join(rows) + (f"\n{c['done']} done ({c['skipped']} earlier), {c['failed']} "
                              f"failed, {c['timeout']} timed out; results in {out_dir}/jobs, "
                              f"summary in {out_dir}/summary.json")
    emit(summary, as_json, text)
    if c["failed"] or c["timeout"]:
        raise click.exceptions.Exit(1)


def main(argv=None) -> int:
    try:
        rv = cli.main(args=argv, prog_name="slipgen", standalone_mode=False)
        return rv if isinstance(rv, int) else 0
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.exceptions.Abort:
        click.echo("slipgen: aborted", err=True)
        return 130
    except click.ClickException as e:
        click.echo(f"slipgen: error: {e.format_message()}", err=True)
        return 2
    except ComputationFailed as e:
        click.echo(f"slipgen: error: {e}", err=True)
        return 1
    except SlipgenError as e:
        click.echo(f"slipgen: error: {e}", err=True)
        return 2
    except KeyboardInterrupt:
        click.echo("slipgen: interrupted", err=True)
        return 130


if __name__ == "__main__":
    sys.exit(main())


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
