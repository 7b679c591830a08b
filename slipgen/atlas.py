"""Gait atlases: a family and every family that bifurcates from it, found automatically.

From the in-place gait (HP; RP for single-stance bipeds) the family is continued in apex
height; at each branch point the crossing family is followed (in dx, forward direction; the
backward one is its mirror image) and searched for branch points again, to a chosen depth.

Each branch is classified on a representative orbit (a quarter along the branch, near its
bifurcation), re-simulated event-based:

    swing oscillations   (sign changes of the leg-angle rate over the stride, the jump at
                          touchdown included) / 2
    retraction           the swing leg moves backward relative to the travel direction just
                          before touchdown (Seyfarth et al. 2003)

and named as the thesis does: one-leg gaits G(2n-1) without and G(2n) with retraction for n
oscillations (G1-G6), single-stance biped gaits R(2n-1)/R(2n), in-phase biped gaits G(...).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .continuation import Branch, Continuation, ContinuationOptions, continue_gait, \
    switch_parameter
from .errors import SolveError
from .io import write_json
from .jobs import ATLAS
from .shooting import Discretisation


@dataclasses.dataclass
class AtlasEntry:
    name: str
    branch: Branch
    parent: str | None
    bifurcation: dict | None
    classification: dict


def classify_branch(cm, solver, br: Branch) -> dict:
    """Swing oscillations per stride and retraction, from an orbit a quarter along the branch
    (near its bifurcation, where the family's character is set; far out a family may change)."""
    m = cm.model
    o = br.points[min(len(br.points) - 1, max(3, len(br.points) // 4))]
    x0 = o.apex_vector(m)
    p = o.param_vector(m)
    from .simulate import Simulator

    st = Simulator(cm, solver.pattern, max_step=o.period / 400).stride(x0, p)  # dense samples
    names = m.state_names
    leg = m.legs[0]
    ia = names.index("d" + str(leg.angle)) if str(leg.angle) in names else None
    dx = o.apex.get(m.role("forward_rate"), 0.0)
    out = {"pattern": solver.pattern.name, "dx_mid": dx, "y_mid": o.apex[m.role("vertical")]}
    if ia is None:
        return out
    rates = st.states[:, ia]
    signs = np.sign(rates[np.abs(rates) > 1e-9])
    changes = int(np.sum(signs[1:] != signs[:-1]))
    td = next((e for e in st.events if e.name.startswith("TD")), None)
    before = td.state[ia] if td is not None else 0.0
    retraction = bool(before * dx < 0) if abs(dx) > 1e-6 else False
    out.update(swing_oscillations=max(1, int(round(changes / 2))), retraction=retraction,
               dalpha_before_touchdown=float(before))
    return out


def gait_name(model, pattern_name: str, cls: dict) -> str:
    n = cls.get("swing_oscillations", 1)
    r = 1 if cls.get("retraction") else 0
    k = 2 * n - 1 + r
    if pattern_name == "single_stance":
        return f"R{k}"
    return f"G{k}"


def build_atlas(cm, gait: str | None = None, y_range: tuple[float, float] | None = None,
                depth: int = ATLAS.depth, max_points: int = ATLAS.max_points,
                branch_points: int = ATLAS.branch_points, ds_max: float = ATLAS.ds_max,
                progress: bool = False, limits: bool = True
                ) -> list[AtlasEntry]:
    m = cm.model
    if gait is None:
        gait = next((g for g in ("HP", "RP") if g in m.gaits), next(iter(m.gaits)))
    vert = m.role("vertical")
    seed_y = m.gaits[gait]["seed"].get("fix", {}).get(vert, 1.2)
    lo, hi = y_range or (ATLAS.y_min, ATLAS.y_max)
    entries: list[AtlasEntry] = []
    start = min(max(seed_y, lo), hi)        # follow the family both ways from inside the range
    up = continue_gait(cm, gait, vert, start, hi, max_points=max_points, ds_max=ds_max,
                       limits=limits)[0]
    if start > lo:
        down = continue_gait(cm, gait, vert, start, lo, max_points=max_points, ds_max=ds_max,
                             limits=limits)[0]
        main = _join(down, up)
    else:
        main = up
    from .orbit import orbit_solver

    solver = orbit_solver(cm, gait)
    entries.append(AtlasEntry(gait, main, None, None, {"pattern": solver.pattern.name}))
    queue = [(entries[0], 1)]
    used: dict[str, int] = {}
    while queue:
        parent, level = queue.pop(0)
        if level > depth:
            continue
        for sp in parent.branch.special_points:
            if sp["type"] != "branch_point":
                continue
            br = _switch(cm, solver, parent.branch, sp, branch_points, ds_max, limits)
            if br is None:
                continue
            cls = classify_branch(cm, solver, br)
            name = gait_name(m, solver.pattern.name, cls)
            used[name] = used.get(name, 0) + 1
            if used[name] > 1:
                name = f"{name}.{used[name]}"
            entry = AtlasEntry(name, br, parent.name, sp, cls)
            entries.append(entry)
            if progress:
                import sys

                print(f"  {name}: from {parent.name} at {sp['parameter']} = {sp['value']:.5g}, "
                      f"{len(br.points)} points, stopped: {br.stop_reason}", file=sys.stderr)
            queue.append((entry, level + 1))
    return entries


def _join(down: Branch, up: Branch) -> Branch:
    pts = list(reversed(down.points)) + up.points[1:]
    sps = sorted(down.special_points + up.special_points, key=lambda s: s["value"])
    stats = {k: down.stats.get(k, 0) + up.stats.get(k, 0) for k in ("points", "time_s",
                                                                     "newton_iterations")}
    return Branch(up.model, up.gait, up.parameter, pts, sps,
                  f"low end: {down.stop_reason}; high end: {up.stop_reason}", up.provenance,
                  stats)


def _switch(cm, solver, parent: Branch, sp: dict, max_points: int, ds_max: float,
            limits: bool = True):
    fixes = parent.provenance.get("fixes", {})
    p = parent.points[0].param_vector(cm.model)
    opt = ContinuationOptions(max_points=max_points, ds=0.02, ds_max=max(ds_max, 0.2),
                              limits=limits)
    base = Continuation(solver, parent.parameter, fixes, p, opt)
    fwd = cm.model.role("forward_rate")
    c2 = Continuation(solver, switch_parameter(cm.model, parent.parameter), fixes, p, opt)
    prob = solver.problem(Discretisation(**sp["discretisation"]))
    starts = base.switch_directions(sp)
    ix = prob.z_names.index(fwd) if fwd in prob.z_names else None
    # the forward-moving direction (its mirror image is the backward branch)
    if ix is not None:
        starts.sort(key=lambda wt: -wt[1][prob.i_z.start + ix])
    for w, t in starts[:1]:
        try:
            return c2.run_from(prob, w, t, (-1e3, 1e3),
                               label=f"from {parent.gait} at {sp['parameter']}="
                                     f"{sp['value']:.6g}")
        except SolveError:
            continue
    return None


def write_atlas(entries: list[AtlasEntry], out: Path, model_name: str,
                forward: str = "dx", vertical: str = "y") -> dict:
    """Branch files, summary.json/.md and the figure; `forward`/`vertical` name the model's
    forward rate and vertical coordinate (the summary's dx and y columns)."""
    from .plot import plot_branches

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for e in entries:
        e.branch.provenance["label"] = e.name
        d = e.branch.to_dict()
        d["name"] = e.name
        d["parent"] = e.parent
        d["classification"] = e.classification
        write_json(out / f"{e.name}.json", d)
        b = e.branch
        dx = b.values(forward) if forward in b.points[0].apex else [0]
        y = b.values(vertical)
        ctrl = next(iter(b.points[0].controls), None)
        c = b.values(ctrl) if ctrl else np.array([o.energy for o in b.points])
        rows.append({
            "name": e.name, "parent": e.parent or "-",
            "bifurcation": f"{e.bifurcation['parameter']} = {e.bifurcation['value']:.5g}"
            if e.bifurcation else "-",
            "points": len(b.points), "y": f"[{min(y):.4g}, {max(y):.4g}]",
            "dx": f"[{min(dx):.4g}, {max(dx):.4g}]",
            (ctrl or "energy"): f"[{min(c):.4g}, {max(c):.4g}]",
            "stable points": sum(bool(o.stable) for o in b.points),
            "oscillations": e.classification.get("swing_oscillations", "-"),
            "retraction": e.classification.get("retraction", "-"),
            "stopped": b.stop_reason})
    keys = list(rows[0])
    for r in rows[1:]:
        keys += [k for k in r if k not in keys]
    md = [f"# Gait atlas of {model_name}", "", "| " + " | ".join(keys) + " |",
          "|" + "---|" * len(keys)]
    md += ["| " + " | ".join(str(r.get(k, "")) for k in keys) + " |" for r in rows]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    write_json(out / "summary.json", {"schema": "slipgen.atlas/1", "model": model_name,
                                      "branches": rows})
    plot_branches([e.branch for e in entries], out / "atlas.png", f"{model_name}: gait atlas",
                  forward, vertical)
    return {"branches": rows, "directory": str(out)}
