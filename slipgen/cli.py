"""The slipgen command line (contract in DESIGN.md).

Every command takes --json (the result on stdout, nothing else there). Bad input or a failed
computation gives one line on stderr and a non-zero exit: 2 for bad input, 1 for a computation
that did not succeed (e.g. a solve that did not converge).
"""
from __future__ import annotations

import sys
from pathlib import Path

import click
import numpy as np

from .errors import ModelError, SlipgenError, SolveError
from . import jobs
from .jobs import ATLAS, CONTINUE, DESIGN


def parse_pairs(values: tuple[str, ...], what: str) -> dict[str, float]:
    """'a=1,b=2' (repeatable) -> {'a': 1.0, 'b': 2.0}."""
    out: dict[str, float] = {}
    for chunk in values:
        for item in chunk.split(","):
            item = item.strip()
            if not item:
                continue
            if "=" not in item:
                raise ModelError(f"{what}: expected NAME=VALUE, got {item!r}")
            k, v = item.split("=", 1)
            try:
                out[k.strip()] = float(v)
            except ValueError:
                raise ModelError(f"{what}: value of {k.strip()!r} is not a number: {v!r}") from None
    return out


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
                          help="extra directory of model files (searched first)")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="slipgen")
def cli():
    """slipgen: gaits of compliant legged templates, from a Lagrangian to Floquet multipliers."""


@cli.command()
@json_opt
@models_opt
def models(as_json, models_dir):
    """List the templates (name, dof, legs, summary, gaits)."""
    from .codegen import open_model
    from .modelinfo import available_models

    rows = []
    for path in available_models(models_dir).values():
        m = open_model(str(path))
        rows.append({"name": m.name, "dof": m.nq, "legs": m.leg_names, "summary": m.summary,
                     "gaits": list(m.gaits), "parameters": m.param_names,
                     "controls": m.control_names, "file": str(path)})
    text = "\n".join(f"{r['name']:22s} dof={r['dof']}  legs={','.join(r['legs']):5s}  "
                     f"{r['summary']}  [gaits: {', '.join(r['gaits']) or '-'}]" for r in rows)
    emit(rows, as_json, text)


@cli.command()
@click.argument("names", nargs=-1)
@click.option("--opt", default="-O1", show_default=True, help="compiler optimisation flag")
@json_opt
@models_opt
def generate(names, opt, as_json, models_dir):
    """Derive, emit and compile models (all when none are named); cached by content hash."""
    from .codegen import CompiledModel, options_at_level
    from .model import available_models

    names = names or tuple(available_models(models_dir))
    out = []
    for name in names:
        m = _template(name, models_dir)
        cm = CompiledModel(m, options_at_level(opt))
        out.append({"model": m.name, "library": str(cm.library), "built": cm.built,
                    "timings_s": cm.timings, "key": cm.key})
    text = "\n".join(f"{r['model']:22s} {'built' if r['built'] else 'cached'}  {r['library']}  "
                     + " ".join(f"{k}={v:.2f}s" for k, v in r["timings_s"].items()) for r in out)
    emit(out, as_json, text)


@cli.command()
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
    data = {"model": m.name, "q": [str(s) for s in m.q], "terms": {k: fmt(v) for k, v in
                                                                    terms.items()}}
    lines = [f"model {m.name}: q = ({', '.join(data['q'])})"]
    for k, v in data["terms"].items():
        lines.append(f"\n{k} =\n{v}" if latex else f"\n{k} =\n{sp.pretty(terms[k], use_unicode=False)}")
    emit(data, as_json, "\n".join(lines))


def _pattern(m, gait):
    from .hybrid import pattern_for
    from .orbit import gait_pattern

    if gait:
        return gait_pattern(m, gait)
    if m.gaits:
        return gait_pattern(m, next(iter(m.gaits)))
    return pattern_for(m, "hop")


@cli.command()
@click.argument("name")
@click.option("--apex", multiple=True, help="apex state, e.g. y=1.3,l=1.0 (others 0, lengths l_0)")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. k_l=12")
@click.option("--control", multiple=True, help="controls, e.g. l_thrust=0.2")
@click.option("--gait", default=None, help="event pattern of this gait (default: the first)")
@click.option("--orbit", "orbit_file", type=click.Path(),
              help="start from this orbit file's apex state, parameters and gait")
@click.option("--strides", default=1, show_default=True, type=click.IntRange(1, 10000))
@click.option("--tol", default=1e-12, show_default=True, type=float, help="integrator tolerance")
@click.option("--plot", type=click.Path(), help="energy and state figure (PNG/PDF)")
@click.option("--animate", type=click.Path(), help="stick-figure animation (GIF)")
@json_opt
@models_opt
def simulate(name, apex, set_, control, gait, orbit_file, strides, tol, plot, animate, as_json,
             models_dir):
    """Simulate strides from an apex state with event detection."""
    from .io import read_json
    from .orbit import Orbit, apex_state
    from .simulate import Simulator, mirrored, simulate_strides

    m = _load(name, models_dir)
    params = parse_pairs(set_, "--set")
    controls = parse_pairs(control, "--control")
    start = parse_pairs(apex, "--apex")
    if orbit_file:
        orb = Orbit.from_dict(read_json(orbit_file))
        if orb.model != m.name:
            raise ModelError(f"{orbit_file} is an orbit of model {orb.model}, not {m.name}")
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
    p = np.array(m.param_vector({**params, **controls}), float)
    x0 = apex_state(m, start, p)
    cm = _compiled(m)
    result = simulate_strides(cm, pattern, x0, p, strides, tol)
    sims = [Simulator(cm, pattern, tol)]
    if pattern.symmetry == "swap":
        sims.append(Simulator(cm, mirrored(pattern), tol))
    names = m.state_names
    out = {"model": m.name, "model_hash": m.hash, "pattern": pattern.name,
           "params": dict(zip(m.param_names, p.tolist())), "strides": []}
    for st in result:
        out["strides"].append({
            "events": [{"name": e.name, "time": e.time, "state": dict(zip(names, e.state.tolist())),
                        "state_after": dict(zip(names, e.state_after.tolist()))}
                       for e in st.events],
            "apex_end": dict(zip(names, st.end.tolist())),
            "period": st.period, "energy": st.energy})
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
        lines.append(f"stride {i + 1}: {ev}\n  apex_end: " +
                     " ".join(f"{k}={v:.6g}" for k, v in s["apex_end"].items()) +
                     f"\n  energy {en['start']:.6g} -> {en['end']:.6g}  (touchdown loss "
                     f"{en['touchdown_loss']:.3g}, dissipated {en['dissipated']:.3g}, thrust "
                     f"{en['thrust_input']:.3g}, liftoff {en['liftoff_input']:.3g}; balance "
                     f"residual {en['balance_residual']:.2g})")
    emit(out, as_json, "\n".join(lines))


@cli.command()
@click.argument("name")
@click.option("--gait", required=True)
@click.option("--fix", multiple=True, help="select the orbit: a section state, control or energy")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. b_l=0.5")
@click.option("--seed", "seed_file", type=click.Path(), help="start from this orbit file")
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
def solve(name, gait, fix, set_, seed_file, passive_file, out, no_floquet, check, energetics,
          tol, mesh_step, as_json, models_dir):
    """Solve for a periodic orbit of a gait (multiple shooting, exact Newton)."""
    from .floquet import stability_lines
    from .io import read_json, write_json
    from .orbit import Orbit

    m = _load(name, models_dir)
    fixes = parse_pairs(fix, "--fix") or None
    params = parse_pairs(set_, "--set")
    for k in params:
        m.param(k)
    seed = Orbit.from_dict(read_json(seed_file)) if seed_file else None
    if seed is not None and seed.model != m.name:
        raise ModelError(f"seed orbit is of model {seed.model}, not {m.name}")
    passive = Orbit.from_dict(read_json(passive_file)) if passive_file else None
    cm = _compiled(m)
    orbit = jobs.solve(cm, gait, fixes, params, seed, passive,
                       jobs.options("solve", {"floquet": not no_floquet, "check": check,
                                              "energetics": energetics,
                                              **mesh_fields(tol, mesh_step)}))
    if out:
        write_json(out, orbit.to_dict())
    d = orbit.to_dict()
    text = (f"{m.name} {gait}: converged in {orbit.stats['iterations']} Newton iterations "
            f"({orbit.stats['time_s'] * 1e3:.1f} ms), residual {orbit.residual:.2g}\n  apex: " +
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


@cli.command("floquet")
@click.argument("orbit_file", type=click.Path())
@click.option("--method", type=click.Choice(["exact", "fd"]), default="exact", show_default=True)
@click.option("--step", default=1e-5, show_default=True, type=float,
              help="finite-difference step (the error V-curve has its minimum near 1e-5)")
@json_opt
@models_opt
def floquet_cmd(orbit_file, method, step, as_json, models_dir):
    """Monodromy matrix and Floquet multipliers of an orbit's stride map."""
    from .floquet import floquet, stability_lines
    from .io import read_json
    from .orbit import Orbit, orbit_solver

    orbit = Orbit.from_dict(read_json(orbit_file))
    m = _load(orbit.model, models_dir)
    if orbit.model_hash != m.hash:
        click.echo(f"slipgen: warning: {orbit_file} was solved with another version of model "
                   f"{m.name}", err=True)
    cm = _compiled(m)
    if step <= 0:
        raise ModelError("--step must be positive")
    fl = floquet(orbit_solver(cm, orbit.gait), orbit, method, step)
    d = fl.to_dict()
    d.update(model=m.name, gait=orbit.gait)
    text = f"{m.name} {orbit.gait} ({method}, {fl.time * 1e3:.1f} ms):" + "".join(
        "\n  " + line for line in stability_lines(d["multipliers"], fl.labels, fl.symmetry,
                                                   fl.stable, fl.note,
                                                   d.get("full_stride_multipliers")))
    emit(d, as_json, text)


@cli.command("continue")
@click.argument("name")
@click.option("--gait", required=True)
@click.option("--from", "from_", required=True, help="start, e.g. y=1.1 (the quantity followed)")
@click.option("--to", "to", required=True, help="end, e.g. y=8.78 (same name as --from)")
@click.option("--fix", multiple=True, help="further fixes (when continuing in a parameter)")
@click.option("--set", "set_", multiple=True, help="parameters, e.g. b_l=0.5")
@click.option("--seed", "seed_file", type=click.Path(), help="start near this orbit file")
@click.option("--max-points", default=CONTINUE.max_points, show_default=True,
              type=click.IntRange(2, 100000))
@click.option("--ds", default=CONTINUE.ds, show_default=True, type=float, help="initial step")
@click.option("--ds-max", default=CONTINUE.ds_max, show_default=True, type=float)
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
def continue_cmd(name, gait, from_, to, fix, set_, seed_file, max_points, ds, ds_max, switch,
                 out, plot, quiet, ignore_limits, tol, mesh_step, as_json, models_dir):
    """Follow a gait family by pseudo-arclength continuation; locate its special points."""
    from .io import read_json, write_json
    from .orbit import Orbit

    m = _load(name, models_dir)
    a, b = parse_pairs((from_,), "--from"), parse_pairs((to,), "--to")
    if len(a) != 1 or len(b) != 1 or set(a) != set(b):
        raise ModelError("--from and --to take one NAME=V each, with the same NAME")
    (param, v0), = a.items()
    v1 = b[param]
    seed = Orbit.from_dict(read_json(seed_file)) if seed_file else None
    cm = _compiled(m)
    command = "slipgen continue " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""
    opts = jobs.options("continue", {"max_points": max_points, "ds": ds, "ds_max": ds_max,
                                     "switch": switch, "limits": not ignore_limits,
                                     **mesh_fields(tol, mesh_step)})
    branches, data = jobs.continue_(cm, gait, param, v0, v1, parse_pairs(fix, "--fix"),
                                    parse_pairs(set_, "--set"), seed, opts,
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
        lines.append(f"{br.model} {br.gait} [{br.provenance.get('label') or 'main'}]: "
                     f"{len(br.points)} points, {q} from {vals[0]:.6g} to {vals[-1]:.6g} "
                     f"({br.stats['time_s']:.2f} s); stopped: {br.stop_reason}")
        for sp in br.special_points:
            lines.append(f"  {sp['type']:13s} at {q} = {sp['value']:.8g}  "
                         + " ".join(f"{k}={v:.6g}" for k, v in sp["controls"].items()))
    if out:
        lines.append(f"wrote {out}")
    emit(data, as_json, "\n".join(lines))


@cli.command()
@click.argument("name")
@click.option("--gait", default=None, help="the in-place gait to start from (default HP or RP)")
@click.option("--out", "out_dir", default="atlas", show_default=True, type=click.Path())
@click.option("--depth", default=ATLAS.depth, show_default=True, type=click.IntRange(0, 5),
              help="levels of branch switching")
@click.option("--y-min", default=ATLAS.y_min, show_default=True, type=float)
@click.option("--y-max", default=ATLAS.y_max, show_default=True, type=float)
@click.option("--max-points", default=ATLAS.max_points, show_default=True,
              type=click.IntRange(2, 100000), help="points of the in-place family (each direction)")
@click.option("--branch-points", default=ATLAS.branch_points, show_default=True,
              type=click.IntRange(2, 100000), help="points of each bifurcating branch")
@click.option("--ds-max", default=ATLAS.ds_max, show_default=True, type=float)
@click.option("--ignore-limits", is_flag=True,
              help="do not stop at physical limits (negative contact force, ...)")
@tol_opt
@step_opt
@json_opt
@models_opt
def atlas(name, gait, out_dir, depth, y_min, y_max, max_points, branch_points, ds_max,
          ignore_limits, tol, mesh_step, as_json, models_dir):
    """A gait family and every family bifurcating from it, classified and named."""
    m = _load(name, models_dir)
    if gait is not None and gait not in m.gaits:
        raise ModelError(f"unknown gait {gait!r} for model {m.name}; known: "
                         f"{', '.join(m.gaits)}")
    cm = _compiled(m)
    opts = jobs.options("atlas", {"depth": depth, "y_min": y_min, "y_max": y_max,
                                  "max_points": max_points, "branch_points": branch_points,
                                  "ds_max": ds_max, "limits": not ignore_limits,
                                  **mesh_fields(tol, mesh_step)})
    info = jobs.atlas(cm, gait, Path(out_dir), opts, progress=not as_json)
    text = (Path(out_dir) / "summary.md").read_text() + f"\nwrote {out_dir}/"
    emit(info, as_json, text)


@cli.command()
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
    from .io import read_json, write_json
    from .optimize import parse_bounds, parse_constraint
    from .orbit import Orbit

    if (minimize is None) == (maximize is None):
        raise ModelError("give exactly one of --minimize QUANTITY or --maximize QUANTITY")
    if out:
        _check_writable(out)
    m = _load(name, models_dir)
    objective, sense = (minimize, "minimize") if minimize else (maximize, "maximize")
    free_names = [f.strip() for chunk in free for f in chunk.split(",") if f.strip()]
    fix_sets = _fix_sets(fix)
    bounds = parse_bounds(bound)
    constraints = [parse_constraint(c) for c in constraint]
    params = parse_pairs(set_, "--set")
    seed = Orbit.from_dict(read_json(seed_file)) if seed_file else None
    if seed is not None and seed.model != m.name:
        raise ModelError(f"seed orbit is of model {seed.model}, not {m.name}")
    cm = _compiled(m)
    results = jobs.optimize(cm, gait, objective, sense, free_names, fix_sets, bounds,
                            constraints, params, seed,
                            jobs.options("optimize", {"hessian": hessian, "max_iter": max_iter}))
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


def _check_writable(path: str) -> None:
    """Refuse an output path that cannot be written before any work is done."""
    import os

    parent = Path(path).resolve().parent
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK):
        raise ModelError(f"cannot write {path}: {probe} is not a writable directory")


@cli.command()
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
    opts = jobs.options("design", {"seed": seed, "generations": generations, "popsize": popsize,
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


@cli.command()
@click.argument("jobs_file", type=click.Path())
@click.option("--workers", type=click.IntRange(1, 1024), default=None,
              help="local worker processes (default: the number of cores)")
@click.option("--scheduler", default=None, help="address of a dask.distributed scheduler")
@click.option("--out", "out_dir", default="batch", show_default=True, type=click.Path())
@json_opt
def batch(jobs_file, workers, scheduler, out_dir, as_json):
    """Run a TOML file of jobs; rerunning resumes (finished jobs are skipped)."""
    from .batch import load_jobs, run_batch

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
    except SolveError as e:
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
