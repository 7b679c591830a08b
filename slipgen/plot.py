"""Figures: stride energies and states (thesis Fig. 3.3), stick-figure animations."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .codegen import CompiledModel  # noqa: E402
from .modelinfo import leg_index  # noqa: E402



def _save(fig, path: str | Path) -> Path:
    """Write the figure (110 dpi) and close it."""
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

def _stride_series(cm: CompiledModel, strides, p):
    legs = cm.model.leg_names
    T, X, E = [], [], []
    t_off = 0.0
    for st, sim in strides:
        for t, x, k in zip(st.times, st.states, st.modes):
            _, s = sim.pattern.phases[k].flags(legs)
            T.append(t_off + t)
            X.append(x)
            E.append(cm.call("energy", x, p, s))
        t_off += st.period
    return np.array(T), np.array(X), np.array(E)


def plot_ground_forces(cm: CompiledModel, panels, path: str | Path) -> Path:
    """Vertical ground reaction force of every leg and their sum over strides, one panel per
    gait: panels = [(title, [(stride, simulator), ...], p)] (thesis Fig. 2.3: walking's M).
    Forces in units of the body weight m_tot g."""
    from .simulate import ground_forces

    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 3.8), squeeze=False)
    for ax, (title, strides, p) in zip(axes[0], panels):
        weight = cm.model.scales(p)["force"]
        t_off, T, F = 0.0, [], []
        for st, sim in strides:
            T.append(t_off + st.times)
            F.append(ground_forces(sim, st, p) / weight)
            t_off += st.period
        T, F = np.concatenate(T), np.concatenate(F)
        for i, leg in enumerate(cm.model.leg_names):
            ax.plot(T, F[:, i], label=f"leg {leg}")
        ax.plot(T, F.sum(axis=1), "k", lw=1.5, label="total")
        ax.axhline(1.0, color="0.7", lw=0.8, ls="--")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time [sqrt(l/g)]")
        ax.set_ylabel("vertical ground force [m g]")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _event_labels(marks: list[tuple[float, str]], gap: float) -> list[tuple[float, str]]:
    """Events closer than `gap` in time share one label ('TD_R/TD_L'), so labels stay apart."""
    out: list[tuple[float, str]] = []
    for t, name in sorted(marks):
        if out and t - out[-1][0] < gap:
            out[-1] = (out[-1][0], out[-1][1] + "/" + name)
        else:
            out.append((t, name))
    return out


def plot_strides(cm: CompiledModel, strides, p, path: str | Path) -> Path:
    """Energies (kinetic, gravitational, elastic, total) and states over the strides."""
    T, X, E = _stride_series(cm, strides, p)
    names = cm.model.state_names
    n = cm.model.nq
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    ax = axes[0]
    for k, lab in enumerate(("kinetic", "gravitational", "elastic")):
        ax.plot(T, E[:, k], label=lab)
    ax.plot(T, E.sum(axis=1), "k", lw=2, label="total")
    t_off, marks = 0.0, []
    for st, _ in strides:
        marks += [(t_off + ev.time, ev.name) for ev in st.events]
        t_off += st.period
    for t, label in _event_labels(marks, 0.015 * max(t_off, 1e-12)):
        ax.axvline(t, color="0.8", lw=0.8)
        ax.text(t, ax.get_ylim()[1], label, rotation=90, va="top", fontsize=7, color="0.4")
    ax.set_ylabel("energy")
    ax.legend(fontsize=8, loc="center right")
    ax.set_title(f"{cm.model.name}: energy over {len(strides)} (half-)stride(s)")
    for i in range(1, n):
        axes[1].plot(T, X[:, i], label=names[i])
        axes[2].plot(T, X[:, n + i], label=names[n + i])
    axes[2].plot(T, X[:, n], label=names[n])
    axes[1].set_ylabel("coordinates")
    axes[2].set_ylabel("velocities")
    axes[2].set_xlabel("time")
    for a in axes[1:]:
        a.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return _save(fig, path)


def animate_strides(cm: CompiledModel, strides, p, path: str | Path, fps: int = 25) -> Path:
    """Stick-figure GIF of the strides (body, legs, feet), resampled uniformly in time."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    T, X, _ = _stride_series(cm, strides, p)
    tt = np.linspace(T[0], T[-1], max(2, int((T[-1] - T[0]) * fps / cm.model.scales(p)["time"] / 2)))
    tt = tt[:400]
    Xi = np.column_stack([np.interp(tt, T, X[:, j]) for j in range(X.shape[1])])
    L = len(cm.model.legs)
    legs = np.array([cm.call("legs", x, p) for x in Xi])
    iy = cm.model.q.index(cm.model.vertical)
    if cm.model.forward is None:           # no horizontal coordinate: the body stays at x = 0
        Xi = np.column_stack([np.zeros(len(Xi)), Xi])
        ix, iy = 0, iy + 1
    else:
        ix = cm.model.q.index(cm.model.forward)
    foot_x = legs[:, [leg_index(j, "foot_x") for j in range(L)]]
    xmin = min(Xi[:, ix].min(), foot_x.min()) - 0.5
    xmax = max(Xi[:, ix].max(), foot_x.max()) + 0.5
    ymax = Xi[:, iy].max() + 0.3
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(-0.1 * ymax, ymax)
    ax.set_aspect("equal")
    ax.axhline(0, color="k", lw=1)
    body, = ax.plot([], [], "o", ms=12, color="tab:blue")
    lines = [ax.plot([], [], "-", lw=2)[0] for _ in range(L)]
    feet = [ax.plot([], [], "s", ms=5, color="k")[0] for _ in range(L)]
    title = ax.set_title("")

    def draw(k):
        x = Xi[k]
        body.set_data([x[ix]], [x[iy]])
        for j in range(L):
            fx, fy = legs[k, leg_index(j, "foot_x")], legs[k, leg_index(j, "foot_y")]
            lines[j].set_data([x[ix], fx], [x[iy], fy])
            feet[j].set_data([fx], [fy])
        title.set_text(f"{cm.model.name}  t = {tt[k]:.2f}")
        return [body, *lines, *feet, title]

    anim = FuncAnimation(fig, draw, frames=len(tt), blit=False)
    path = Path(path)
    anim.save(path, writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path


SPECIAL_MARKERS = {"branch_point": "o", "symmetry_breaking": "s", "period_doubling": "d",
                   "pattern_change": "^"}
ROUND_OFF = 1e-9


def _denoise(v: np.ndarray) -> np.ndarray:
    """Values that are round-off about zero (|v| < 1e-9 throughout) as exact zeros."""
    return np.zeros_like(v) if np.all(np.abs(v) < ROUND_OFF) else v


def plot_branches(branches, path: str | Path, title: str = "", forward: str = "dx",
                  vertical: str = "y", names: list[str] | None = None) -> Path:
    """Branches projected on (dx, y, dalpha) as thesis Figs. 3.8-3.11 (solid: stable, dashed:
    unstable), thrust or energy along each, and the largest non-trivial |multiplier|. Each
    branch is labelled by its family name (`names`, else its label); an axis whose values are
    round-off about zero on every branch is drawn as exactly zero."""
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401

    many = len(branches) > 10
    fig = plt.figure(figsize=(15 if many else 13, 4.5 + (len(branches) // 12) * 0.4 * many))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax2 = fig.add_subplot(1, 3, 2)
    axm = fig.add_subplot(1, 3, 3)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"] if not many else \
        [plt.get_cmap("tab20")(i) for i in range(20)]
    for k, br in enumerate(branches):
        col = colors[k % len(colors)]
        pts = br.points
        apex = pts[0].apex
        dxn = forward
        dan = next((n for n in ("dalpha", "dalpha_R", "dq1") if n in apex), None)
        X = _denoise(np.array([o.apex[dxn] for o in pts]) if dxn in apex else
                     np.zeros(len(pts)))
        Y = np.array([o.apex[vertical] for o in pts])
        A = _denoise(np.array([o.apex[dan] for o in pts])) if dan else np.zeros(len(pts))
        ctrl = next(iter(pts[0].controls), None)
        C = np.array([o.controls[ctrl] if ctrl else o.energy for o in pts])
        stab = np.array([bool(o.stable) for o in pts])
        mu = np.array([max((abs(complex(*m)) for m, lab in zip(o.multipliers or [],
                                                                  o.multiplier_labels or [])
                            if not lab), default=np.nan) for o in pts])
        label = names[k] if names else (br.provenance.get("family") or
                                        br.provenance.get("label") or br.gait)
        if label in ("main", ""):
            label = br.gait
        for seg_mask, ls in ((stab, "-"), (~stab, "--")):
            Xs, Ys, As, Cs, Ms = (np.where(seg_mask, v, np.nan) for v in (X, Y, A, C, mu))
            ax3.plot(Xs, Ys, As, ls, color=col)
            ax2.plot(Ys, Cs, ls, color=col)
        ax2.plot([], [], "-", color=col, label=label)
        if many:        # the family's name at its far end, on the projection
            ax3.text(X[-1], Y[-1], A[-1], label, fontsize=5, color=col)
        axm.semilogy(Y, mu, ".-", ms=3, color=col)
        for sp in br.special_points:
            ax3.scatter(_denoise(np.array([sp["apex"].get(dxn, 0.0)])),
                        [sp["apex"][vertical]],
                        _denoise(np.array([sp["apex"][dan] if dan else 0.0])),
                        color="k", marker=SPECIAL_MARKERS.get(sp["type"], "x"), s=20)
    ax3.set_xlabel(forward)
    ax3.set_ylabel(vertical)
    ax3.set_zlabel(dan or "")
    ax2.set_xlabel(f"apex height {vertical}")
    ax2.set_ylabel(ctrl if branches and next(iter(branches[0].points[0].controls), None)
                   else "energy")
    if many:
        fig.legend(*ax2.get_legend_handles_labels(), loc="lower center", fontsize=7,
                   ncol=min(12, len(branches)), frameon=False)
    else:
        ax2.legend(fontsize=7)
    axm.axhline(1, color="k", lw=0.8)
    axm.set_xlabel(f"apex height {vertical}")
    axm.set_ylabel("max |non-trivial multiplier|")
    fig.suptitle((title + "\n" if title else "") + "solid: stable, dashed: unstable; "
                 "o branch point, s symmetry breaking, d period doubling, ^ pattern change, "
                 "x other", fontsize=9)
    rows = -(-len(branches) // 12) if many else 0
    fig.subplots_adjust(left=0.03, right=0.98, wspace=0.3, top=0.85,
                        bottom=0.12 + 0.05 * rows)
    return _save(fig, path)


def plot_cost_of_transport(named_branches, path: str | Path, title: str = "") -> Path | None:
    """Cost of transport against mean forward speed (distance / stride time), one curve per
    family (solid: stable, dashed: unstable), from the points' shooting ledgers; None when
    no family moves forward."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    drawn = 0
    for k, (name, br) in enumerate(named_branches):
        pts = [o for o in br.points if o.energetics and o.energetics.get("cost_of_transport")]
        if len(pts) < 2:
            continue
        col = colors[drawn % len(colors)]
        v = np.array([o.energetics["speed"] for o in pts])
        c = np.array([o.energetics["cost_of_transport"] for o in pts])
        stab = np.array([bool(o.stable) for o in pts])
        ax.semilogy(np.where(stab, v, np.nan), np.where(stab, c, np.nan), "-", color=col)
        ax.semilogy(np.where(~stab, v, np.nan), np.where(~stab, c, np.nan), "--", color=col)
        ax.plot([], [], "-", color=col, label=name)
        drawn += 1
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("mean forward speed (distance / stride time)")
    ax.set_ylabel("cost of transport  W+ / (m g d)")
    ax.set_title((title + ": " if title else "") + "cost of transport", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
