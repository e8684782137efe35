"""The commissioning-in-the-cell section: the measurement's residuals per row, its verdict
and conditioning, and the misplacement robustness table (before / against the measured
part / after re-planning) with a small inline SVG bar plot. Self-contained HTML (no
scripts, no external resources), embeddable in any report page."""

from __future__ import annotations

import html
from typing import Any

from cellsvc.calibration.robustness import DIRECTIONS

_STYLE = ("<style>.cal table{border-collapse:collapse;font:13px sans-serif}"
          ".cal td,.cal th{border:1px solid #ccc;padding:2px 6px;text-align:right}"
          ".cal .bad{color:#b00;font-weight:bold}.cal .ok{color:#070}</style>")


def _esc(x: Any) -> str:
    return html.escape(str(x))


def residuals_html(cal: dict[str, Any]) -> str:
    """Residual per measurement row (mm) with the verdict and the conditioning."""
    res = cal.get("residuals_mm") or []
    ver = cal.get("verdict") or {}
    cond = cal.get("conditioning") or {}
    thr = float(ver.get("threshold_mm") or 0.5)
    labels = cal.get("labels") or [f"row {i + 1}" for i in range(len(res))]
    cad = (cal.get("extra") or {}).get("signed_distance_cad_mm")
    rows = []
    for i, (lab, r) in enumerate(zip(labels, res, strict=False)):
        w = min(200.0, 200.0 * float(r) / max(thr, 1e-9))
        cls = "bad" if r > thr else "ok"
        at_cad = f"<td>{float(cad[i]):+.3f}</td>" if cad and i < len(cad) else ""
        rows.append(f"<tr><td>{_esc(lab)}</td>{at_cad}<td class='{cls}'>{float(r):.3f}</td>"
                    f"<td style='text-align:left'><svg width='210' height='10'>"
                    f"<rect width='{w:.1f}' height='10' fill='{'#c33' if r > thr else '#4a4'}'/>"
                    f"<line x1='200' x2='200' y1='0' y2='10' stroke='#000'/></svg></td></tr>")
    weak = ", ".join(cond.get("weak_directions") or []) or "none"
    k = cal.get("kuka") or {}
    frame = ", ".join(f"{a} {float(k[a]):.3f}" for a in "XYZABC" if a in k)
    corr = (cal.get("extra") or {}).get("correction_from_cad")
    corr_html = ""
    if corr:
        t = ", ".join(f"{float(v):+.3f}" for v in corr["translation_mm"])
        r = ", ".join(f"{float(v):+.3f}" for v in corr["rpy_deg"])
        corr_html = (f"<p>registered vs CAD pose (in the part frame): translation ({t}) mm, "
                     f"rotation rpy ({r})° = {float(corr['angle_deg']):.3f}°</p>")
    return (f"<h3>{_esc(cal.get('kind', 'calibration'))}: {_esc(cal.get('frame_name', ''))}"
            f" = {_esc(frame)}</h3>"
            f"<p class='{'ok' if ver.get('ok') else 'bad'}'>{_esc(ver.get('message', ''))}</p>"
            f"{corr_html}"
            f"<p>conditioning: rank {_esc(cond.get('rank'))}/{_esc(cond.get('n_unknowns'))}, "
            f"condition number {float(cond.get('condition_number') or 0):.3g}, weakly "
            f"determined: {_esc(weak)}</p>"
            "<table><tr><th>row</th>"
            + ("<th>distance to the surface at the CAD pose, mm</th>" if cad else "")
            + "<th>residual mm</th><th>vs threshold "
            f"{thr:.3f} mm</th></tr>{''.join(rows)}</table>")


def robustness_html(tables: dict[str, dict[str, Any]]) -> str:
    """Columns: one robustness report (``RobustnessReport.to_dict()``) per name."""
    names = list(tables)
    head = "".join(f"<th>{_esc(n)}</th>" for n in names)
    rows = []
    for d in DIRECTIONS:
        cells = []
        for n in names:
            lim = next((x for x in tables[n].get("limits", []) if x["direction"] == d), None)
            if lim is None:
                cells.append("<td>–</td>")
                continue
            v = lim.get("limit_mm", lim.get("limit_deg"))
            cls = "bad" if lim["bounded_by"] == "baseline" else ""
            cells.append(f"<td class='{cls}' title='{_esc(lim['reason'])}'>{float(v):.3f} "
                         f"<small>({_esc(lim['bounded_by'])})</small></td>")
        unit = "deg" if d.startswith("r") else "mm"
        rows.append(f"<tr><th>{d} ({unit})</th>{''.join(cells)}</tr>")
    sentences = "".join(f"<li><b>{_esc(n)}</b>: {_esc(t.get('sentence', ''))}</li>"
                        for n, t in tables.items())
    return (f"<ul>{sentences}</ul><table><tr><th>direction</th>{head}</tr>{''.join(rows)}"
            f"</table>{_plot(tables)}")


def _plot(tables: dict[str, dict[str, Any]]) -> str:
    """Grouped horizontal bars of the symmetric band per axis, one colour per column;
    translation and rotation scaled to their own maxima."""
    colours = ("#4a7", "#c73", "#37c", "#999")
    axes = ("x", "y", "z", "rx", "ry", "rz")
    sym = {n: t.get("symmetric") or {} for n, t in tables.items()}
    tmax = max([float(s.get(a, 0)) for s in sym.values() for a in axes[:3]] + [1e-9])
    rmax = max([float(s.get(a, 0)) for s in sym.values() for a in axes[3:]] + [1e-9])
    bh, gap = 8, 6
    parts, y = [], 4
    for a in axes:
        parts.append(f"<text x='0' y='{y + bh * len(sym) / 2 + 4:.0f}' font-size='11'>"
                     f"±{a}</text>")
        for i, (_, s) in enumerate(sym.items()):
            v = float(s.get(a, 0.0))
            w = 260.0 * v / (rmax if a.startswith("r") else tmax)
            unit = "°" if a.startswith("r") else " mm"
            parts.append(f"<rect x='30' y='{y}' width='{w:.1f}' height='{bh}' "
                         f"fill='{colours[i % len(colours)]}'/><text x='{34 + w:.0f}' "
                         f"y='{y + bh}' font-size='9'>{v:.3f}{unit}</text>")
            y += bh
        y += gap
    legend = " ".join(f"<span style='color:{colours[i % len(colours)]}'>■ {_esc(n)}</span>"
                      for i, n in enumerate(sym))
    return (f"<p>{legend}</p><svg width='360' height='{y}' role='img' "
            f"aria-label='misplacement robustness'>{''.join(parts)}</svg>")


def calibration_section(calibration: dict[str, Any] | None,
                        robustness: dict[str, dict[str, Any]] | None) -> str:
    """The whole section (an ``<section>`` element)."""
    body = [_STYLE, "<section class='cal'><h2>Commissioning in the cell</h2>"]
    if calibration:
        body.append(residuals_html(calibration))
    if robustness:
        body.append("<h3>Misplacement robustness of the program (unchanged joint motion)</h3>")
        body.append(robustness_html(robustness))
    body.append("</section>")
    return "".join(body)


def calibration_page(title: str, calibration: dict[str, Any] | None,
                     robustness: dict[str, dict[str, Any]] | None) -> str:
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{_esc(title)}</title>"
            f"</head><body><h1>{_esc(title)}</h1>{calibration_section(calibration, robustness)}"
            "</body></html>")
