"""The report's "Free moves and clearance" section (issue 22): every free move with how it
was made (direct, or a planned detour with its knots), its smallest clearance along the
timed motion, and the whole-program verification (timed trajectory and written programs)."""

from __future__ import annotations

import html
from typing import Any


def _mm(v: Any) -> str:
    return "-" if v is None else f"{float(v) * 1e3:.1f} mm"


def free_moves_section(traj: Any, summary: dict[str, Any]) -> str:
    """HTML of the section ('' when the program was not collision-verified)."""
    rep = getattr(traj, "report", None) or {}
    clear = rep.get("clearance")
    if not clear:
        return ""
    rows = []
    for m in rep.get("free_moves", []):
        how = "direct" if m["direct"] else f"<b>detour</b> ({m['knots']} knots, OMPL)"
        rows.append(f"<tr><td>{html.escape(str(m['move']))}</td><td>{how}</td>"
                    f"<td>{_mm(m.get('timed_min_clearance_m'))}</td>"
                    f"<td>{_mm(m.get('direct_clearance_m')) if not m['direct'] else '-'}</td>"
                    f"<td>{float(m['plan_s']) * 1e3:.0f} ms</td></tr>")
    head = ("<tr><th>move</th><th>how</th><th>min clearance (timed)</th>"
            "<th>direct move would come to</th><th>planning</th></tr>")
    written = summary.get("written_clearance") or {}
    wtxt = "; ".join(f"{html.escape(t)}: {'clear' if w['ok'] else 'VIOLATES'}, min "
                     f"{w['min_clearance_mm']} mm over {w['points']} points"
                     for t, w in written.items())
    return (
        "<h2>Free moves and clearance</h2>"
        f"<p class='note'>Every motion of the program (home moves, process, approach, "
        f"retract, free moves) is checked against the cell with the safety distance "
        f"{_mm(clear['safety_distance_m'])}: {clear['samples']} samples spaced so that no "
        f"body point moves more than half the safety distance between two samples near an "
        f"obstacle. Smallest sampled clearance {_mm(clear['min_clearance_m'])}, guaranteed "
        f"between the samples {_mm(clear['guaranteed_m'])}.</p>"
        + (f"<p class='note'>Written programs replayed joint-linearly between their points: "
           f"{wtxt}.</p>" if wtxt else "")
        + f"<table class='kv'>{head}{''.join(rows)}</table>")
