"""Gait atlases: every family a model's in-place gaits lead to, found automatically.

From each in-place gait the model ships (HP, RP, ...) the family is continued in apex height.
At every special point a family leaves it is followed into its own pattern (continuation/
switching): a branch point of the same pattern (forward direction; the backward family is its
mirror image), symmetry breaking (a tied gait's antisymmetric multiplier through +1 or -1: the
untied pattern, or the untied half stride; a half-stride multiplier through -1: the full
stride), period doubling (two strides as one). Each new family is searched again, to a chosen
depth (an in-place family found on the way like a start; past a pattern change at any depth),
one switching level at a time, its families on forked workers; a special point at an orbit
already switched at on another branch is skipped. A family that cannot be followed (corrector, simulation or a physical stop at its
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
from .errors import SimulationError, SlipgenError, SolveError
from .io import read_json, write_json
from .jobs import ATLAS
from .shooting import Discretisation

IN_PLACE = 1e-6          # |dx| below this (in sqrt(g l_0)) is in place
SAME_ORBIT = 1e-4        # special points whose apex states and controls differ by less than
                         # this (relative, max norm) are one orbit (each located to 1e-8 in y)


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
    along the branch (near its bifurcation, where the family's character is set; an in-place
    family may start moving further on, past another bifurcation)."""
    from .simulate import Simulator

    m = cm.model
    o = br.points[min(len(br.points) - 1, max(3, len(br.points) // 4))]
    x0 = o.apex_vector(m)
    p = o.param_vector(m)
    pattern = solver.pattern
    fwd = m.role("forward_rate")
    dx = float(o.apex.get(fwd, 0.0)) if fwd else 0.0
    out = {"pattern": pattern.spec, "dx_mid": dx, "y_mid": o.apex[m.role("vertical")],
           "in_place": bool(abs(dx) < IN_PLACE)}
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


class OrbitIndex:
    """The orbits at which families were already switched from, by branch: a special point
    on another branch at the same orbit (the point a family was born at, seen again from the
    family itself, or from its leg mirror image) leads back into families already followed."""

    def __init__(self, model):
        self.model = model
        try:
            self.mirror = model.leg_symmetry() if len(model.legs) > 1 else None
        except SlipgenError:
            self.mirror = None
        self.items: list[tuple[np.ndarray, str, str]] = []

    def vector(self, sp: dict) -> np.ndarray:
        m = self.model
        apex = sp.get("apex") or {}
        return np.array([apex.get(n, np.nan) for n in m.state_names] +
                        [(sp.get("controls") or {}).get(n, 0.0) for n in m.control_names],
                        float)

    def _same(self, a, b) -> bool:
        d = np.abs(a - b)
        return bool(np.all(np.isfinite(d)) and
                    np.max(d) <= SAME_ORBIT * max(1.0, float(np.max(np.abs(a)))))

    def find(self, sp: dict, branch: str) -> str | None:
        """What an earlier switch at the same orbit on another branch was ('B at y = v')."""
        x = self.vector(sp)
        n = len(self.model.state_names)
        xs = [x]
        if self.mirror is not None:
            xs.append(np.r_[self.mirror.apply(x[:n]), x[n:]])
        for v, b, what in self.items:
            if b != branch and any(self._same(v, y) for y in xs):
                return what
        return None

    def add(self, sp: dict, branch: str) -> None:
        self.items.append((self.vector(sp), branch,
                           f"{sp['type']} on {branch} at {sp['parameter']} = "
                           f"{sp['value']:.6g}"))


def build_atlas(cm, gait: str | None = None, y_range: tuple[float, float] | None = None,
                depth: int = ATLAS.depth, max_points: int = ATLAS.max_points,
                branch_points: int = ATLAS.branch_points, ds_max: float = ATLAS.ds_max,
                progress: bool = False, limits: bool = True, out: Path | None = None,
                failures: list | None = None, step: float | None = None,
                accuracy: float | None = None, skipped: list | None = None,
                workers: int = 1, seeds: tuple = ()) -> list[AtlasEntry]:
    """Every family reachable from the in-place gaits (or `gait`), to `depth` switches; an
    in-place family found on the way is searched like a start (its switches count from 1), and
    a family goes on past its pattern changes at any depth (the piece in the adjacent pattern
    is the same family, not a switch).
    A special point at the orbit of one already switched at on another branch is not
    switched at again (listed in `skipped`). With `out`, each branch is written when finished
    and branches found there are reused. The families of one switching level are independent:
    with workers > 1 they are computed on that many forked processes (same results, in the
    same order, to the tolerances: each starts from the state at its level's start).
    `seeds` (orbits, e.g. from `slipgen seed`) start families of their own besides: each is
    continued in the forward speed both ways from its orbit (branch_points each way), named by
    its classification, and searched like a start."""
    m = cm.model
    mesh = {"step": step, "accuracy": accuracy}
    failures = [] if failures is None else failures
    skipped = [] if skipped is None else skipped
    seen = OrbitIndex(m)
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

    failed = (SlipgenError, np.linalg.LinAlgError, ValueError)

    starts = list(starts) + list(seeds)

    def start_key(g):
        return f"main|{g}" if isinstance(g, str) else f"seed|{_seed_key(m, g)}"

    def main_task(g):
        if isinstance(g, str):
            return lambda: _main_branch(cm, g, vert, lo, hi, max_points, ds_max, limits, mesh)
        return lambda: _seed_branch(cm, g, branch_points, ds_max, limits, mesh)

    todo = [g for g in starts if start_key(g) not in done]
    results = dict(zip([start_key(g) for g in todo],
                       _run_wave([main_task(g) for g in todo], workers, failed)))
    queue = []
    for g in starts:
        key = start_key(g)
        if key in done:
            entry = done[key]
            used[entry.name.split(".")[0]] = used.get(entry.name.split(".")[0], 0) + 1
            entries.append(entry)
        else:
            ok, main = results[key]
            if not ok:
                failures.append({"family": g if isinstance(g, str) else
                                 f"seed orbit ({g.pattern})", "from": None, "error": main})
                continue
            if isinstance(g, str):
                entry = AtlasEntry(unique(g), main, None, None, {"pattern": g}, key)
            else:
                main, cls = main
                entry = AtlasEntry(unique(gait_name(m, main.gait, cls)), main, "seed", None,
                                   cls, key)
            record(entry)
        queue.append((entry, 1, not isinstance(g, str)))

    def switch_task(parent, sp):
        def run():
            solver = _solver_of(cm, parent.branch, mesh)
            br = _switch(cm, solver, parent.branch, sp, branch_points, ds_max, limits)
            return br, classify_branch(cm, _solver_of(cm, br, mesh), br, sp)
        return run

    while queue:            # one wave per switching level: its families are independent
        wave, queue = queue, []
        slots = []          # in order: a family read back, or a switch to run
        for parent, level, promoted in wave:
            for sp in parent.branch.special_points:
                if sp["type"] not in SWITCHABLE:
                    continue
                if level > depth and sp["type"] != "pattern_change":
                    continue        # a family goes on past its pattern changes at any depth
                where = {"from": parent.name, "type": sp["type"],
                         "parameter": sp["parameter"], "value": sp["value"]}
                if not sp.get("reliable", True):
                    failures.append({"family": None, **where,
                                     "error": "not followed: the stride map is ill-conditioned "
                                              "there (largest multiplier above 1e4)"})
                    continue
                earlier = seen.find(sp, parent.name)
                if earlier is not None:
                    skipped.append({**where,
                                    "reason": f"the orbit of {earlier}, switched at already"})
                    continue
                seen.add(sp, parent.name)
                key = _special_key(parent.name, sp)
                slots.append((parent, sp, key, level, promoted, done.get(key)))
        tasks = [switch_task(parent, sp) for parent, sp, _, _, _, d in slots if d is None]
        results = iter(_run_wave(tasks, workers, failed))
        for parent, sp, key, level, promoted, entry in slots:
            if entry is not None:
                used[entry.name.split(".")[0]] = used.get(entry.name.split(".")[0], 0) + 1
                entries.append(entry)
            else:
                ok, value = next(results)
                if not ok:
                    failures.append({"family": None, "from": parent.name, "type": sp["type"],
                                     "parameter": sp["parameter"], "value": sp["value"],
                                     "error": value})
                    if progress:
                        print(f"  (from {parent.name} at {sp['parameter']} = "
                              f"{sp['value']:.5g}: {value})", file=sys.stderr)
                    continue
                br, cls = value
                entry = AtlasEntry(unique(gait_name(m, br.gait, cls)), br, parent.name, sp,
                                   cls, key)
                record(entry)
            queue.append((entry, *(_next_level(entry, level, promoted)
                                   if sp["type"] != "pattern_change" else (level, promoted))))
    return entries


_WAVE: list = []            # the tasks of the running wave (forked workers inherit them)


def _attempt(task, failed: tuple) -> tuple[bool, object]:
    """(True, result), or (False, why): the error's message, or for an error of no expected
    kind (a defect in slipgen) its type too, so one family's defect does not end the atlas."""
    try:
        return True, task()
    except failed as e:
        return False, str(e)
    except Exception as e:      # noqa: BLE001 - recorded with its type, the atlas goes on
        return False, f"internal error ({type(e).__name__}: {e})"


def _wave_task(i: int, failed: tuple):
    return _attempt(_WAVE[i], failed)


def _worker_init(parent: int) -> None:
    """A batch worker's set-up (Ctrl-C to the parent alone, end with it), and OpenBLAS on one
    thread: its threads busy-wait, and two workers each with a BLAS thread on two cores (the
    matrices here are 100 x 100) spent most of their time in exec_blas."""
    from .batch import worker_init as batch_init

    batch_init(parent)
    single_threaded_blas()


def single_threaded_blas() -> None:
    """Set every OpenBLAS this process has loaded (numpy's, scipy's) to one thread."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "openblas" in line.lower()}
    except OSError:
        return
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                     "openblas_set_num_threads64_", "openblas_set_num_threads"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(1)
                break


def _run_wave(tasks: list, workers: int, failed: tuple) -> list[tuple[bool, object]]:
    """(True, result) or (False, the error's message) of each task, in order; with workers > 1
    on forked processes, which inherit everything computed so far (nothing is pickled on the
    way in: the tasks are closures over this process's objects; the results come back
    pickled). A worker that dies fails its task, with the reason."""
    global _WAVE
    if workers <= 1 or len(tasks) <= 1:
        return [_attempt(t, failed) for t in tasks]
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    _WAVE = tasks
    pool = ProcessPoolExecutor(max_workers=min(workers, len(tasks)),
                               mp_context=mp.get_context("fork"), initializer=_worker_init,
                               initargs=(os.getpid(),))
    try:
        futs = [pool.submit(_wave_task, i, failed) for i in range(len(tasks))]
        out = []
        for f in futs:
            try:
                out.append(f.result())
            except Exception as e:      # a worker that died (killed, out of memory)
                out.append((False, f"worker died: {type(e).__name__}: {e}"))
        pool.shutdown(wait=True)
        return out
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        for child in mp.active_children():
            child.terminate()
        raise
    finally:
        _WAVE = []


def _next_level(entry: AtlasEntry, level: int, promoted: bool) -> tuple[int, bool]:
    """(switching level, promoted) of a new family: an in-place family found on the way (legs
    in opposition, ...) is searched like a start, once per line of descent; any other family
    one level deeper."""
    if entry.classification.get("in_place") and not promoted:
        return 1, True
    return level + 1, promoted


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


def _seed_key(m, orbit) -> str:
    """A seed orbit's start key: its pattern and apex state (rounded to 1e-6)."""
    apex = ",".join(f"{orbit.apex.get(n, 0.0):.6f}" for n in m.state_names)
    return f"{orbit.gait}|{apex}"


def _seed_branch(cm, orbit, branch_points, ds_max, limits, mesh=None):
    """(branch, classification) of a seed orbit's family: continued in the forward speed
    both ways from the orbit, branch_points each way."""
    from .orbit import orbit_solver

    m = cm.model
    fwd = m.role("forward_rate")
    solver = orbit_solver(cm, orbit.gait, **(mesh or {}))
    p = orbit.param_vector(m)
    v = float(orbit.apex.get(fwd, 0.0))
    opt = ContinuationOptions(max_points=branch_points, ds=0.02, ds_max=max(ds_max, 0.2),
                              limits=limits, ds_near=None)
    halves = [Continuation(solver, fwd, {}, p, opt).run(orbit, v, end, label="seed")
              for end in (-1e3, 1e3)]
    br = _join(*halves)
    return br, classify_branch(cm, solver, br)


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
                              limits=limits, ds_near=None)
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
    try:
        return c2.run_from(prob, w, t, (-1e3, 1e3), label=label)
    except SolveError as e:
        # a pattern with a zero-duration phase (feet landing together) can follow only the
        # direction in which that phase grows: the backward family, mirror image of the
        # forward one with the other leg first
        first = str(e)
    w, t = starts[1]
    try:
        return c2.run_from(prob, w, t, (-1e3, 1e3), label=label)
    except SolveError as e:
        second = str(e)
    # where both directions run a zero phase backwards: the forward one with that phase's
    # events swapped
    swapped = []
    for w, t in starts:
        try:
            new = base.run_reordered(sp, w, t, c2.parameter, label)
            if new is not None:
                return new
        except SolveError as e:
            swapped.append(str(e))
    raise SolveError(f"forward: {first}; backward: {second}" +
                     ("".join(f"; {e}" for e in swapped) if swapped else
                      " (no zero phase runs backwards to first order along either direction: "
                      "not reordered)"))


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
                forward: str = "dx", vertical: str = "y", failures: list | None = None,
                skipped: list | None = None) -> dict:
    """Branch files, summary.json/.md (a row per family, then the families that could not be
    followed, with the reason, and the special points not switched at because their orbit was
    switched at already) and the figure; `forward`/`vertical` name the model's forward rate
    and vertical coordinate (the summary's dx and y columns)."""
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
    skipped = skipped or []
    if skipped:
        md += ["", "## Special points not switched at (their orbit was switched at already)",
               "", "| on | at | why |", "|---|---|---|"]
        md += [f"| {k['from']} | {k['type']} {k['parameter']} = {k['value']:.6g} | "
               f"{k['reason']} |" for k in skipped]
    (out / "summary.md").write_text("\n".join(md) + "\n")
    write_json(out / "summary.json", {"schema": "slipgen.atlas/1", "model": model_name,
                                      "branches": rows, "failures": failures,
                                      "skipped": skipped})
    cot = None
    if entries:
        from .plot import plot_cost_of_transport

        plot_branches([e.branch for e in entries], out / "atlas.png",
                      f"{model_name}: gait atlas", forward, vertical,
                      names=[e.name for e in entries])
        cot = plot_cost_of_transport([(e.name, e.branch) for e in entries],
                                     out / "cost_of_transport.png", model_name)
    return {"branches": rows, "failures": failures, "skipped": skipped,
            "directory": str(out),
            "cost_of_transport_figure": str(cot) if cot else None}
