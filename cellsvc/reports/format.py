"""Summary values as a person reads them: human labels, units, rounded numbers, index
lists truncated with a count. The JSON artifacts keep the raw values."""

from __future__ import annotations

from typing import Any

MAX_LIST = 8  # list items shown before "… (N in all)"

# key -> (label, formatter name)
LABELS: dict[str, tuple[str, str]] = {
    "program": ("Program", "str"),
    "robot": ("Robot", "str"),
    "planner": ("Planner", "str"),
    "poses": ("Path poses", "int"),
    "segments": ("Path segments", "int"),
    "plan_ok": ("Plan status", "status"),
    "plan_hash": ("Plan identity (hash)", "hash"),
    "cellsvc_version": ("cellsvc version", "str"),
    "seed": ("Seed", "int"),
    "job_id": ("Job", "str"),
    "cycle_time_s": ("Cycle time", "s"),
    "speed_not_held": ("Process speed not held", "speed"),
    "utilisation": ("Peak share of joint limits", "utilisation"),
    "failure": ("Failure", "failure"),
    "max_position_deviation_mm": ("Largest position deviation used", "mm"),
    "max_orientation_deviation_deg": ("Largest orientation deviation used", "deg"),
    "max_tolerance_use": ("Largest share of a tolerance band used", "pct"),
    "min_clearance_mm": ("Smallest clearance to an obstacle", "mm"),
    "min_joint_margin": ("Smallest joint margin (1 = centred, 0 = at a limit)", "ratio"),
    "cycle_time_split_s": ("Cycle time split", "split"),
    "timings_s": ("Compute time", "timings"),
}


def label(key: str) -> str:
    if key in LABELS:
        return LABELS[key][0]
    words = key.replace("_", " ")
    for suffix, unit in ((" mm", "mm"), (" deg", "deg"), (" m s", "m/s"), (" s", "s")):
        if words.endswith(suffix):
            return f"{words[: -len(suffix)].capitalize()} ({unit})"
    return words.capitalize()


def num(v: float, digits: int = 4) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000 or a < 1e-3:
        return f"{v:.3g}"
    return f"{v:.{digits}g}"


def index_list(items: list[Any], max_items: int = MAX_LIST) -> str:
    shown = ", ".join(str(x) for x in items[:max_items])
    if len(items) > max_items:
        return f"{shown}, … ({len(items)} in all)"
    return shown or "none"


def _generic(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return num(v)
    if isinstance(v, dict):
        return "; ".join(f"{label(str(k))}: {_generic(x)}" for k, x in v.items())
    if isinstance(v, list | tuple):
        if v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return index_list(list(v))
        if v and all(isinstance(x, dict) for x in v):
            return " | ".join(_generic(x) for x in v[:MAX_LIST]) + (
                f" | … ({len(v)} in all)" if len(v) > MAX_LIST else "")
        return index_list([_generic(x) for x in v])
    return "–" if v is None else str(v)


def _speed(entries: list[dict[str, Any]]) -> str:
    if not entries:
        return "held on every process segment"
    out = []
    for d in entries[:MAX_LIST]:
        why = sorted({s.get("reason", "") for s in d.get("slow", [])} - {""})
        out.append(f"segment {d.get('name') or d.get('segment')}: requested "
                   f"{d.get('requested_m_s', 0) * 1e3:.0f} mm/s, mean "
                   f"{d.get('mean_m_s', 0) * 1e3:.0f}, min {d.get('min_m_s', 0) * 1e3:.0f} mm/s"
                   f" ({', '.join(why) or 'stops'})")
    if len(entries) > MAX_LIST:
        out.append(f"… ({len(entries)} segments in all)")
    return "; ".join(out)


def value(key: str, v: Any) -> str:
    kind = LABELS.get(key, ("", "generic"))[1]
    try:
        if kind == "status":
            return "executable" if v else "FAILED"
        if kind == "hash":
            return f"{str(v)[:12]}…"
        if kind == "s":
            return f"{float(v):.2f} s"
        if kind == "mm":
            return f"{float(v):.2f} mm"
        if kind == "deg":
            return f"{float(v):.2f}°"
        if kind == "pct":
            return f"{float(v):.0%}"
        if kind == "ratio":
            return f"{float(v):.3f}"
        if kind == "int":
            return f"{int(v):,}"
        if kind == "speed":
            return _speed(list(v))
        if kind == "failure":
            return str(v.get("message") or v.get("reason"))
        if kind == "utilisation":
            return "; ".join(f"{k} {max(x) if isinstance(x, list) and x else x:.0%}"
                             for k, x in v.items())
        if kind == "split":
            tot = max(sum(v.values()), 1e-9)
            return ", ".join(f"{k} {x:.2f} s ({x / tot:.0%})" for k, x in v.items())
        if kind == "timings":
            return " · ".join(f"{k.removesuffix('_s').replace('_', ' ')} {x:.2f} s"
                              for k, x in v.items())
    except (TypeError, ValueError, AttributeError):
        pass
    return _generic(v)


def rows(summary: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(label, formatted value, raw value as a tooltip) per summary entry."""
    out = []
    for k, v in summary.items():
        raw = str(v) if not isinstance(v, list | dict) or len(str(v)) < 300 else ""
        out.append((label(k), value(k, v), raw))
    return out
