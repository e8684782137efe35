"""Report figures of the dynamics (issue 27): joint torque use against the limits, and the
predicted contact force of a contact process against the desired force."""

from __future__ import annotations

from typing import Any

import numpy as np

from cellsvc.reports.plots import _plt, _shade_traj, png


def torque_use(traj: Any, torque: dict[str, Any]) -> bytes:
    """|tau_j| / tau_max_j per joint over time (RNEA on the timed samples), 1.0 = limit."""
    plt = _plt()
    prof = torque.get("profile", {})
    t = np.asarray(prof.get("t", []), dtype=float)
    u = np.asarray(prof.get("use", []), dtype=float).reshape(len(t), -1)
    fig, ax = plt.subplots(figsize=(8.5, 2.9))
    if traj is not None:
        _shade_traj(ax, traj)
    tau = torque.get("tau_max_nm", [])
    for j in range(u.shape[1]):
        lab = f"A{j + 1} ({tau[j]:.0f} N m)" if j < len(tau) else f"A{j + 1}"
        ax.plot(t, u[:, j], lw=1.0, label=lab)
    ax.axhline(1.0, color="#c00", lw=1.2, ls="--", label="limit (1.0)")
    peak = float(np.max(u)) if u.size else 0.0
    ax.set_ylim(0, max(1.1, peak * 1.05))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|torque| / limit", fontsize=8)
    ax.set_title(f"joint torque (RNEA, tool load included): peak {peak:.0%} of the limit",
                 fontsize=9, loc="left")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    return png(fig)


def contact_force(contact: dict[str, Any]) -> bytes:
    """Predicted normal force along every stroke: nominal part and the part misplaced by
    +-shift along its normal, with the desired force and the +-10 % band."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 3.0))
    f_d = float(contact["force_n"])
    x0 = 0.0
    for st in contact["strokes"]:
        s = np.asarray(st["s_m"], dtype=float) + x0
        ax.plot(s, st["force_n"], color="#1f77b4", lw=1.2)
        for key, col in (("force_plus_n", "#2ca02c"), ("force_minus_n", "#d62728")):
            if key in st:
                ax.plot(s, st[key], color=col, lw=0.9, ls=":")
        x0 = float(s[-1]) + 0.01 if len(s) else x0
    ax.axhline(f_d, color="k", lw=1.0, ls="--")
    ax.axhspan(0.9 * f_d, 1.1 * f_d, color="#ddd", zorder=0)
    sh = contact.get("misplacement_m", 0.001) * 1e3
    ax.plot([], [], color="#1f77b4", label="nominal part")
    ax.plot([], [], color="#2ca02c", ls=":", label=f"part {sh:+.0f} mm toward the tool")
    ax.plot([], [], color="#d62728", ls=":", label=f"part {-sh:+.0f} mm away")
    ax.set_xlabel("path length along the strokes (m)")
    ax.set_ylabel("normal force (N)", fontsize=8)
    ax.set_title(f"predicted contact force (spring model), desired {f_d:g} N (grey: +-10 %)",
                 fontsize=9, loc="left")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    return png(fig)
