"""Gait atlases: every family a model's in-place gaits lead to, found automatically.

From each in-place gait the model ships (HP, RP, ...) the family is continued in apex height.
At every special point a family leaves it is followed into its own pattern (continuation/
switching): a branch point of the same pattern (forward direction; the backward family is its
mirror image), symmetry breaking (a tied gait's antisymmetric multiplier through +1 or -1: the
untied pattern, or the untied half stride; a half-stride multiplier through -1: the full
stride), period doubling (two strides as one). Each new family is searched again, to a chosen
depth. A family that cannot be followed (corrector, simulation or a physical stop at its
start) is recorded with the reason and the atlas goes on; branch files are written as they are
finished, and a second run on the same directory keeps them (it resumes).

Each family is classified on a representative orbit (a quarter along the branch, near its
bifurcation), re-simulated event-based: the footfall pattern (legs together, alternating half a
stride apart, or one after the other), forward or in place, swing oscillations (sign changes of
the leg-angle rate over the stride / 2) and retraction (the swing leg moving backward relative
to the travel direction just before touchdown, Seyfarth et al. 2003). Names after Gan et al.
2018b and the thesis: in place HP (legs together), GP (together, legs swinging in opposition),
RP (alternating), SP (one after the other, touchdowns less than a quarter stride apart);
forward H, R, S likewise, numbered 2n - 1 + r for n oscillations with r = 1 for retraction (the
thesis's G1-G6 of the one-leg hopper; Gan et al.'s R1-R6, H1, H2); W for double support without
flight; a suffix a for alternating footfalls with unequal halves (a broken half-stride
symmetry), x2 for a period-doubled family. Names are the tool's reading of the footfalls and
swing, not a claim that a family is the one Gan et al. gave that name.
"""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from .continuation import Branch, Continuation, ContinuationOptions, continue_gait, \
    switch_parameter
from .continuation.switching import SWITCHABLE
from .errors import SimulationError, SlipgenError
from .io import read_json, write_json
from .jobs import ATLAS
from .shooting import Discretisation

IN_PLACE = 1e-6          # |dx| below this (in sqrt(g l_0)) is in place


@dataclasses.dataclass
class AtlasEntry:
    name: str
    branch: Branch
    parent: str | None
    bifurcation: dict | None
    classification: dict
    key: str = ""


def classify_branch(cm, solver, br: Branch, bifurcation: dict | None = None) -> dict:
    """Footfalls, travel, swing oscillations per stride and retraction, from an orbit a quarter
    along the branch (near its bifurcation, where the family's character is set)."""
    from .simulate import Simulator

    m = cm.model
    o = br.points[min(len(br.points) - 1, max(3, len(br.points) // 4))]
    x0 = o.apex_vector(m)
    p = o.param_vector(m)
    pattern = solver.pattern
    fwd = m.role("forward_rate")
    dx = float(o.apex.get(fwd, 0.0)) if fwd else 0.0
    out = {"pattern": pattern.spec, "dx_mid": dx, "y_mid": o.apex[m.role("vertical")],
           "in_place": bool(max(abs(v) for v in br.values(fwd)) < IN_PLACE) if fwd else True}
    td: dict[str, float] = {}
    for ev, rec in zip(pattern.events, o.events):
        if ev.kind == "touchdown":
            for leg in ev.legs:
                td.setdefault(leg, rec["time"])
    if len(m.legs) == 1:
        footfall = "one leg"
    elif pattern.symmetry == "swap" and len(td) < len(m.legs):
        footfall = "alternating"             # the other leg lands in the mirrored half
    else:
        times = [td.get(leg, np.inf) for leg in m.leg_names]
        gap = (max(times) - min(times)) / o.period
        gap = min(gap, 1 - gap)
        footfall = "together" if gap < 1e-6 else "sequential" if gap < 0.25 else \
            "alternating, unequal halves"
        out["touchdown_gap"] = float(gap)
    out["footfall"] = footfall
    out["flight"] = any(not ph.contact for ph in pattern.phases)
    out["doubled"] = bool(bifurcation and bifurcation.get("type") == "period_doubling")
    try:
        st = Simulator(cm, pattern, max_step=o.period / 400).stride(x0, p)  # dense samples
    except SimulationError as e:
        out["classification_error"] = str(e)
        return out
    names = m.state_names
    leg = m.legs[0]
    ia = names.index("d" + str(leg.angle)) if str(leg.angle) in names else None
    if ia is None:
        return out
    rates = st.states[:, ia]
    signs = np.sign(rates[np.abs(rates) > 1e-9])
    changes = int(np.sum(signs[1:] != signs[:-1]))
    first_td = next((e for e in st.events if e.name.startswith("TD")), None)
    before = first_td.state[ia] if first_td is not None else 0.0
    retraction = bool(before * dx < 0) if abs(dx) > IN_PLACE else False
    if footfall == "together" and len(m.legs) > 1 and pattern.symmetry != "tied":
        ib = names.index(str(m.legs[1].angle))
        i0 = names.index(str(leg.angle))
        amp = np.max(np.abs(st.states[:, i0]))
        out["opposed"] = bool(amp > 1e-6 and np.max(np.abs(st.states[:, i0] +
                                                          st.states[:, ib])) < 1e-3 * amp)
    out.update(swing_oscillations=max(1, int(round(changes / 2))), retraction=retraction,
               dalpha_before_touchdown=float(before))
    return out


def gait_name(model, pattern_name: str, cls: dict) -> str:
    """Family name from its classification (module docstring)."""
    n = cls.get("swing_oscillations", 1)
    k = 2 * n - 1 + (1 if cls.get("retraction") else 0)
    foot = cls.get("footfall", "one leg")
    place = cls.get("in_place", False)
    if not cls.get("flight", True):
        base = "W"
    elif foot == "one leg":
        base = "HP" if place else "G"
    elif foot.startswith("alternating"):
        base = "RP" if place else "R"
    elif foot == "together":
        base = ("GP" if cls.get("opposed") else "HP") if place else "H"
    else:
        base = "SP" if place else "S"
    name = base if base in ("HP", "RP") and place else f"{base}{k}"
    if foot == "alternating, unequal halves":
        name += "a"
    return name + ("x2" if cls.get("doubled") else "")


def in_place_gaits(model) -> list[str]:
    """The shipped gaits whose seed is in place (no forward speed fixed or given)."""
    fwd = model.role("forward_rate")
    out = []
    for g, spec in model.gaits.items():
        seed = spec.get("seed", {})
        moving = abs(seed.get("fix", {}).get(fwd, 0.0)) > IN_PLACE or \
            abs(seed.get("apex", {}).get(fwd, 0.0)) > IN_PLACE
        if not moving:
            out.append(g)
    return out or [next(iter(model.gaits))]


def _special_key(parent: str, sp: dict) -> str:
    return f"{parent}|{sp['type']}|{sp.get('switch')}|{sp['parameter']}={sp['value']:.6f}"


def build_atlas(cm, gait: str | None = None, y_range: tuple[float, float] | None = None,
                depth: int = ATLAS.depth, max_points: int = ATLAS.max_points,
                branch_points: int = ATLAS.branch_points, ds_max: float = ATLAS.ds_max,
                progress: bool = False, limits: bool = True, out: Path | None = None,
                failures: list | None = None, step: float | None = None,
                accuracy: float | None = None) -> list[AtlasEntry]:
    """Every family reachable from the in-place gaits (or `gait`), to `depth` switches.
    With `out`, each branch is written when finished and branches found there are reused."""
    m = cm.model
    mesh = {"step": step, "accuracy": accuracy}
    failures = [] if failures is None else failures
    done = _load_done(out) if out is not None else {}
    starts = [gait] if gait else in_place_gaits(m)
    vert = m.role("vertical")
    lo, hi = y_range or (ATLAS.y_min, ATLAS.y_max)
    entries: list[AtlasEntry] = []
    used: dict[str, int] = {}

    def unique(name):
        used[name] = used.get(name, 0) + 1
        return name if used[name] == 1 else f"{name}.{used[name]}"

    def record(entry):
        entries.append(entry)
        if out is not None:
            _write_branch(out, entry)
        if progress:
            b = entry.branch
            src = "" if entry.bifurcation is None else (
                f" from {entry.parent} ({entry.bifurcation['type']}) at "
                f"{entry.bifurcation['parameter']} = {entry.bifurcation['value']:.5g},")
            print(f"  {entry.name}:{src} {len(b.points)} points, stopped: {b.stop_reason}",
                  file=sys.stderr)

    queue = []
    for g in starts:
        key = f"main|{g}"
        if key in done:
            entry = done[key]
            used[entry.name] = used.get(entry.name, 0) + 1
            entries.append(entry)
        else:
            try:
                main = _main_branch(cm, g, vert, lo, hi, max_points, ds_max, limits, mesh)
            except (SlipgenError, np.linalg.LinAlgError) as e:
                failures.append({"family": g, "from": None, "error": str(e)})
                continue
            entry = AtlasEntry(unique(g), main, None, None, {"pattern": g}, key)
            record(entry)
        queue.append((entry, g, 1))
    while queue:
        parent, g, level = queue.pop(0)
        if level > depth:
            continue
        solver = _solver_of(cm, parent.branch, mesh)
        for sp in parent.branch.special_points:
            if sp["type"] not in SWITCHABLE:
                continue
            if not sp.get("reliable", True):
                failures.append({"family": None, "from": parent.name, "type": sp["type"],
                                 "parameter": sp["parameter"], "value": sp["value"],
                                 "error": "not followed: the stride map is ill-conditioned "
                                          "there (largest multiplier above 1e4)"})
                continue
            key = _special_key(parent.name, sp)
            if key in done:
                entry = done[key]
                used[entry.name.split(".")[0]] = used.get(entry.name.split(".")[0], 0) + 1
                entries.append(entry)
                queue.append((entry, g, level + 1))
                continue
            try:
                br = _switch(cm, solver, parent.branch, sp, branch_points, ds_max, limits)
                new_solver = _solver_of(cm, br, mesh)
                cls = classify_branch(cm, new_solver, br, sp)
            except (SlipgenError, np.linalg.LinAlgError, ValueError) as e:
                failures.append({"family": None, "from": parent.name, "type": sp["type"],
                                 "parameter": sp["parameter"], "value": sp["value"],
                                 "error": str(e)})
                if progress:
                    print(f"  (from {parent.name} at {sp['parameter']} = {sp['value']:.5g}: "
                          f"{e})", file=sys.stderr)
                continue
            entry = AtlasEntry(unique(gait_name(m, new_solver.pattern.name, cls)), br,
                               parent.name, sp, cls, key)
            record(entry)
            queue.append((entry, g, level + 1))
    return entries


def _solver_of(cm, br: Branch, mesh: dict | None = None):
    from .orbit import orbit_solver

    return orbit_solver(cm, br.gait, **(mesh or {}))


def _main_branch(cm, gait, vert, lo, hi, max_points, ds_max, limits, mesh=None) -> Branch:
    m = cm.model
    seed_y = m.gaits[gait]["seed"].get("fix", {}).get(vert, 1.2)
    start = min(max(seed_y, lo), hi)        # follow the family both ways from inside the range
    up = continue_gait(cm, gait, vert, start, hi, max_points=max_points, ds_max=ds_max,
                       limits=limits, **(mesh or {}))[0]
    if start > lo:
        down = continue_gait(cm, gait, vert, start, lo, max_points=max_points, ds_max=ds_max,
                             limits=limits, **(mesh or {}))[0]
        return _join(down, up)
    return up


def _join(down: Branch, up: Branch) -> Branch:
    pts = list(reversed(down.points)) + up.points[1:]
    sps = sorted(down.special_points + up.special_points, key=lambda s: s["value"])
    stats = {k: down.stats.get(k, 0) + up.stats.get(k, 0) for k in ("points", "time_s",
                                                                     "newton_iterations")}
    return Branch(up.model, up.gait, up.parameter, pts, sps,
                  f"low end: {down.stop_reason}; high end: {up.stop_reason}", up.provenance,
                  stats)


def _switch(cm, solver, parent: Branch, sp: dict, max_points: int, ds_max: float,
            limits: bool = True) -> Branch:
    """The family leaving special point sp of `parent` (forward direction at a branch point)."""
    fixes = parent.provenance.get("fixes", {})
    p = parent.points[0].param_vector(cm.model)
    opt = ContinuationOptions(max_points=max_points, ds=0.02, ds_max=max(ds_max, 0.2),
                              limits=limits)
    base = Continuation(solver, parent.parameter, fixes, p, opt)
    label = f"from {parent.provenance.get('label') or parent.gait} ({sp['type']}) at " \
            f"{sp['parameter']}={sp['value']:.6g}"
    if sp["switch"] != "same":
        return base.switch(sp, parent.parameter, label)[0]
    fwd = cm.model.role("forward_rate")
    c2 = Continuation(solver, switch_parameter(cm.model, parent.parameter), fixes, p, opt)
    prob = solver.problem(Discretisation(**sp["discretisation"]))
    starts = base.switch_directions(sp)
    ix = prob.z_names.index(fwd) if fwd in prob.z_names else None
    if ix is not None:       # the forward-moving direction (the backward one is its mirror)
        starts.sort(key=lambda wt: -wt[1][prob.i_z.start + ix])
    w, t = starts[0]
    return c2.run_from(prob, w, t, (-1e3, 1e3), label=label)


def _write_branch(out: Path, e: AtlasEntry) -> None:
    out.mkdir(parents=True, exist_ok=True)
    e.branch.provenance["label"] = e.name
    d = e.branch.to_dict()
    d.update(name=e.name, parent=e.parent, classification=e.classification, atlas_key=e.key,
             bifurcation=None if e.bifurcation is None else
             {k: v for k, v in e.bifurcation.items() if k not in ("orbit", "unknowns",
                                                                  "tangent")})
    write_json(out / f"{e.name}.json", d)


def _load_done(out: Path) -> dict[str, AtlasEntry]:
    """Branches an earlier run wrote to `out`, by their atlas key (resume)."""
    done = {}
    if not out.is_dir():
        return done
    for f in sorted(out.glob("*.json")):
        try:
            d = read_json(f)
        except SlipgenError:
            continue
        if not isinstance(d, dict) or not d.get("atlas_key") or "points" not in d:
            continue
        try:
            br = Branch.from_dict(d)
        except (SlipgenError, KeyError, TypeError, ValueError):
            continue
        done[d["atlas_key"]] = AtlasEntry(d["name"], br, d.get("parent"), d.get("bifurcation"),
                                          d.get("classification", {}), d["atlas_key"])
    return done


def stable_ranges(b: Branch, name: str) -> str:
    """The parameter intervals of a branch where its orbits are stable ('-' for none)."""
    vals = b.values(name)
    runs, start = [], None
    for i, o in enumerate(b.points + [None]):
        st = o is not None and bool(o.stable)
        if st and start is None:
            start = i
        if not st and start is not None:
            seg = vals[start:i]
            runs.append(f"[{seg.min():.4g}, {seg.max():.4g}]")
            start = None
    return ", ".join(runs) or "-"


def write_atlas(entries: list[AtlasEntry], out: Path, model_name: str,
                forward: str = "dx", vertical: str = "y", failures: list | None = None) -> dict:
    """Branch files, summary.json/.md (a row per family, then the families that could not be
    followed, with the reason) and the figure; `forward`/`vertical` name the model's forward
    rate and vertical coordinate (the summary's dx and y columns)."""
    from .plot import plot_branches

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for e in entries:
        _write_branch(out, e)
        b = e.branch
        dx = b.values(forward) if forward and forward in b.points[0].apex else np.zeros(1)
        y = b.values(vertical)
        ctrl = next(iter(b.points[0].controls), None)
        c = b.values(ctrl) if ctrl else np.array([o.energy for o in b.points])
        bif = e.bifurcation
        rows.append({
            "name": e.name, "parent": e.parent or "-",
            "bifurcation": f"{bif['type']} at {bif['parameter']} = {bif['value']:.6g}"
            if bif else "-",
            "pattern": b.gait, "points": len(b.points),
            "y": f"[{min(y):.4g}, {max(y):.4g}]", "dx": f"[{min(dx):.4g}, {max(dx):.4g}]",
            (ctrl or "energy"): f"[{min(c):.4g}, {max(c):.4g}]",
            "stable points": sum(bool(o.stable) for o in b.points),
            f"stable {b.parameter}": stable_ranges(b, b.parameter),
            "footfall": e.classification.get("footfall", "-"),
            "oscillations": e.classification.get("swing_oscillations", "-"),
            "retraction": e.classification.get("retraction", "-"),
            "stopped": b.stop_reason})
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    md = [f"# Gait atlas of {model_name}", ""]
    if rows:
        md += ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        md += ["| " + " | ".join(str(r.get(k, "")) for k in keys) + " |" for r in rows]
    failures = failures or []
    if failures:
        md += ["", "## Families that could not be followed", "",
               "| from | at | reason |", "|---|---|---|"]
        md += [f"| {f.get('from') or f.get('family')} | "
               f"{f.get('type', 'start')} {f.get('parameter', '')}"
               f"{'' if f.get('value') is None else ' = %.6g' % f['value']} | "
               f"{f['error'].replace('|', '/')} |" for f in failures]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    write_json(out / "summary.json", {"schema": "slipgen.atlas/1", "model": model_name,
                                      "branches": rows, "failures": failures})
    cot = None
    if entries:
        from .plot import plot_cost_of_transport

        plot_branches([e.branch for e in entries], out / "atlas.png",
                      f"{model_name}: gait atlas", forward, vertical,
                      names=[e.name for e in entries])
        cot = plot_cost_of_transport([(e.name, e.branch) for e in entries],
                                     out / "cost_of_transport.png", model_name)
    return {"branches": rows, "failures": failures, "directory": str(out),
            "cost_of_transport_figure": str(cot) if cot else None}
