"""Report figures as PNG bytes (matplotlib, Agg): functions over plan/trajectory data.

Every figure states its units and what good looks like: joints normalised to their limits
(3.66) with the limits drawn, velocity/acceleration as a share of the limit with the 1.0
line, deviations inside their tolerance bands, clearance against the safety distance,
process segments shaded.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from cellsvc.model import ManufacturingPath, ProcessSpec

AXES = ("x", "y", "z", "rx", "ry", "rz")
AXIS_LABELS = {"x": "x (mm)", "y": "y (mm)", "z": "z (mm)", "rx": "rx (deg)",
               "ry": "ry (deg)", "rz": "rz (deg)"}
PROCESS_SHADE = "#dbe8f8"
AIR_SHADE = "#fbe7c8"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png(fig: Any, dpi: int = 90) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def _shade_path(ax: Any, path: ManufacturingPath | None) -> None:
    if path is None or len(path.segments) < 2:
        return
    for s in path.segments:
        ax.axvspan(s.start - 0.5, s.stop - 0.5,
                   color=PROCESS_SHADE if s.kind == "process" else AIR_SHADE, lw=0, zorder=0)


def _shade_traj(ax: Any, traj: Any) -> None:
    for s in traj.segments:
        t0, t1 = traj.t[s.start], traj.t[min(s.stop, len(traj.t) - 1)]
        ax.axvspan(t0, t1, color=PROCESS_SHADE if s.kind == "process" else AIR_SHADE, lw=0,
                   zorder=0)


def _shade_note(ax: Any) -> None:
    from matplotlib.patches import Patch

    h, lab = ax.get_legend_handles_labels()
    h += [Patch(color=PROCESS_SHADE), Patch(color=AIR_SHADE)]
    lab += ["process", "air move"]
    ax.legend(h, lab, ncol=min(len(lab), 9), fontsize=7, loc="upper left",
              bbox_to_anchor=(0, -0.22))


def joints_normalised(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                      path: ManufacturingPath | None = None,
                      t: np.ndarray | None = None, traj: Any = None) -> bytes:
    """(3.66) q_bar in [-1, 1] per joint, the limits at +-1 (Fig. 5.7/5.11)."""
    plt = _plt()
    qbar = (2 * q - (q_max + q_min)) / (q_max - q_min)
    fig, ax = plt.subplots(figsize=(8.5, 3))
    x = np.arange(len(q)) if t is None else t
    if traj is not None and t is not None:
        _shade_traj(ax, traj)
    else:
        _shade_path(ax, path)
    for j in range(q.shape[1]):
        ax.plot(x, qbar[:, j], lw=1.2, label=f"A{j + 1}")
    for v in (-1, 1):
        ax.axhline(v, color="#c00", lw=1.2, ls="--")
    ax.text(x[0], 1.02, "joint limit", color="#c00", fontsize=7, va="bottom")
    ax.set_ylim(-1.15, 1.15)
    ax.set_xlabel("pose index" if t is None else "time (s)")
    ax.set_ylabel("normalised joint value\n(−1 = lower, +1 = upper limit)", fontsize=8)
    ax.grid(alpha=0.3)
    _shade_note(ax)
    return png(fig)


def joint_margin_plot(margin: np.ndarray, path: ManufacturingPath | None = None) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 2.4))
    _shade_path(ax, path)
    ax.plot(margin, color="#333", lw=1.2, label="joint margin")
    i = int(np.argmin(margin))
    ax.plot([i], [margin[i]], "v", color="#c00", label=f"minimum {margin[i]:.3f} at pose {i}")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("pose index")
    ax.set_ylabel("margin (1 = centred,\n0 = at a limit)", fontsize=8)
    ax.grid(alpha=0.3)
    _shade_note(ax)
    return png(fig)


def utilisation_series(traj: Any, v_max: np.ndarray, a_max: np.ndarray | None
                       ) -> tuple[np.ndarray, list[tuple[np.ndarray, str]]]:
    """(interval start times, [(ratio (M-1, dof), name)]): per interval of the trajectory the
    largest |qd| / v_max and |qdd| / a_max of the cubic Hermite spline the trajectory IS
    (``timing.verify.hermite_extrema``: the measure the timing verification and the summary's
    utilisation use; the accelerations stored at the knots are not what moves)."""
    from cellsvc.timing.verify import hermite_extrema

    vmax_i, amax_i = hermite_extrema(np.asarray(traj.t), np.asarray(traj.q),
                                     np.asarray(traj.qd))
    out = [(vmax_i / v_max, "velocity")]
    if a_max is not None:
        out.append((amax_i / a_max, "acceleration"))
    return np.asarray(traj.t)[:-1], out


def utilisation_peaks(traj: Any, v_max: np.ndarray, a_max: np.ndarray | None
                      ) -> dict[str, tuple[float, int]]:
    """name -> (peak share of the limit, joint index): the one source of the plot's title,
    its caption and the summary line."""
    _, series = utilisation_series(traj, v_max, a_max)
    out = {}
    for u, name in series:
        if u.size:
            k, j = np.unravel_index(int(np.nanargmax(u)), u.shape)
            out[name] = (float(u[k, j]), int(j))
    return out


def limits_utilisation(traj: Any, v_max: np.ndarray, a_max: np.ndarray | None) -> bytes:
    """|qd| / v_max and |qdd| / a_max per joint over time (per interval, the spline's
    maximum), with the 1.0 line; titles from :func:`utilisation_peaks`."""
    plt = _plt()
    t0, series = utilisation_series(traj, v_max, a_max)
    peaks = utilisation_peaks(traj, v_max, a_max)
    fig, axs = plt.subplots(len(series), 1, figsize=(8.5, 2.3 * len(series) + 0.6),
                            sharex=True)
    axs = np.atleast_1d(axs)
    for ax, (u, name) in zip(axs, series, strict=True):
        lab = f"{name} / limit"
        _shade_traj(ax, traj)
        for j in range(u.shape[1]):
            ax.step(t0, u[:, j], where="post", lw=1.0, label=f"A{j + 1}")
        ax.axhline(1.0, color="#c00", lw=1.2, ls="--", label="limit (1.0)")
        ax.set_ylim(0, max(1.1, float(np.nanmax(u)) * 1.05) if u.size else 1.1)
        ax.set_ylabel(lab, fontsize=8)
        ax.grid(alpha=0.3)
        peak, pj = peaks.get(name, (0.0, 0))
        ax.set_title(f"{lab}: peak {peak:.0%} of the limit (A{pj + 1})", fontsize=9,
                     loc="left")
    axs[-1].set_xlabel("time (s)")
    _shade_note(axs[-1])
    return png(fig)


def utilisation_caption(peaks: dict[str, tuple[float, int]], tol: float = 1e-3) -> str:
    """The caption, from the same peaks as the titles."""
    bits = [f"{n} peak {p:.0%} (A{j + 1})" for n, (p, j) in peaks.items()]
    over = [n for n, (p, _) in peaks.items() if p > 1.0 + tol]
    verdict = ("every joint stays within its limits" if not over else
               f"the {' and '.join(over)} limit is exceeded")
    return ("1.0 is the limit; per interval the largest value of the spline the controller "
            f"is given: {', '.join(bits)}: {verdict}.")


def deviations_vs_tolerance(dev: np.ndarray, process: ProcessSpec,
                            path: ManufacturingPath) -> bytes:
    """Each component's used deviation inside its band (Fig. 5.9/5.12)."""
    from cellsvc.viewer.scene import tolerance_use

    plt = _plt()
    use, _ = tolerance_use(dev, process, path)
    fig, axs = plt.subplots(2, 3, figsize=(9.5, 4.6), sharex=True)
    fig.subplots_adjust(hspace=0.32, wspace=0.28)
    x = np.arange(len(dev))
    for c, (a, ax) in enumerate(zip(AXES, axs.ravel(), strict=True)):
        scale = 1e3 if c < 3 else 180 / np.pi
        _shade_path(ax, path)
        # Bands may differ per segment: draw each segment's band over its poses.
        modes = set()
        for si, seg in enumerate(path.segments):
            t = process.for_segment(si)[a]
            modes.add(t.mode)
            xs = [seg.start - 0.5, seg.stop - 0.5]
            if t.mode == "window":
                ax.fill_between(xs, t.min * scale, t.max * scale, color="#cfe8cf", zorder=1)
                ax.hlines([t.min * scale, t.max * scale], *xs, color="#3a8a3a", lw=1, zorder=2)
        ax.plot(x, dev[:, c] * scale, color="#1a1a1a", lw=1.1, zorder=3)
        if modes == {"free"}:
            what = "free (redundant)"
        elif modes == {"exact"}:
            worst = float(np.max(np.abs(dev[:, c]))) * scale if len(dev) else 0.0
            what = f"exact: max {worst:.2g} {'mm' if c < 3 else 'deg'}"
            # numeric noise of an exact component must not look like a deviation
            lim = max(0.1, 1.2 * worst)
            ax.set_ylim(-lim, lim)
        else:
            what = f"max {use[:, c].max():.0%} of the band used"
        ax.set_title(f"{AXIS_LABELS[a]}: {what}", fontsize=8.5)
        ax.grid(alpha=0.3)
    for ax in axs[-1]:
        ax.set_xlabel("pose index")
    from matplotlib.patches import Patch

    fig.legend([Patch(color="#cfe8cf"), plt.Line2D([], [], color="#1a1a1a")],
               ["tolerance band", "deviation used"], loc="lower center", ncol=2, fontsize=8,
               bbox_to_anchor=(0.5, -0.04))
    return png(fig)


def clearance_plot(clear: np.ndarray, names: list[str], process: ProcessSpec,
                   path: ManufacturingPath | None) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 2.6))
    _shade_path(ax, path)
    for i in range(clear.shape[1]):
        ax.plot(clear[:, i] * 1e3, lw=1.2, label=names[i] if i < len(names) else f"obstacle {i}")
    soft = process.collision.soft_activation_distance * 1e3
    hard = process.collision.hard_min_distance * 1e3
    ax.axhline(soft, color="#d08000", ls="--", lw=1.1, label=f"safety distance {soft:.0f} mm")
    ax.axhline(hard, color="#c00", ls="-", lw=1.1, label=f"contact / hard limit {hard:.0f} mm")
    ax.set_ylim(bottom=min(0.0, float(np.nanmin(clear)) * 1e3 - 5))
    ax.set_xlabel("pose index")
    ax.set_ylabel("clearance (mm)")
    ax.grid(alpha=0.3)
    _shade_note(ax)
    return png(fig)


def cycle_time_split(traj: Any) -> tuple[bytes, dict[str, float]]:
    """Horizontal bar: time in process vs air moves; returns (png, seconds per kind)."""
    plt = _plt()
    split = {"process": 0.0, "air": 0.0}
    for s in traj.segments:
        dt = float(traj.t[min(s.stop, len(traj.t) - 1)] - traj.t[s.start])
        split["process" if s.kind == "process" else "air"] += dt
    fig, ax = plt.subplots(figsize=(8.5, 1.1))
    left = 0.0
    for s in traj.segments:
        dt = float(traj.t[min(s.stop, len(traj.t) - 1)] - traj.t[s.start])
        ax.barh(0, dt, left=left, color="#1f6fd1" if s.kind == "process" else "#e08a00",
                edgecolor="white", lw=0.5)
        left += dt
    total = max(sum(split.values()), 1e-9)
    ax.set_yticks([])
    ax.set_xlabel("time (s)")
    ax.set_title(f"cycle {total:.2f} s: process {split['process']:.2f} s "
                 f"({split['process'] / total:.0%}), air moves {split['air']:.2f} s "
                 f"({split['air'] / total:.0%})", fontsize=9, loc="left")
    return png(fig), split
