"""The study report: one self-contained HTML file, its plots embedded as PNG data URIs."""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from app.study import plots

_STYLE = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 2em auto; max-width: 1150px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 12px; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; } td.path, th.path { text-align: left; font-family: monospace; }
.failed { color: #a00; } img { max-width: 100%; } h3 { font-family: monospace; font-size: 13px; }
"""


def _img(png: bytes, alt: str) -> str:
    data = base64.b64encode(png).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}">'


def _fmt(x, digits: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return html.escape(str(x))


def _kinds(d: dict[str, int]) -> str:
    return ", ".join(f"{html.escape(k)} {v}" for k, v in d.items()) or "-"


def render_report(sessions: list[dict[str, Any]], summary: dict[str, Any], *, title: str,
                  progress: Callable[[float], None] | None = None) -> str:
    """The report's HTML text."""
    ok = [s for s in sessions if s.get("ok")]
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_STYLE}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             f"<p>{len(sessions)} log(s), {summary['failed']} failed; generated "
             f"{datetime.now(UTC).isoformat(timespec='seconds')}. Every log was run through the "
             "feedback pipeline (docs/study.md).</p>", "<h2>Study</h2>", "<table>"]
    pct = summary["grasp_force_percentiles_n"]
    rows = [("sessions analysed", len(ok)), ("duration, s", summary["duration_s"]),
            ("frames", summary["frames"]), ("lost frames", summary["lost_frames"]),
            ("peak grasp force, N", summary["max_grasp_force_n"]),
            ("grasp force p50 / p90 / p99, N",
             " / ".join(_fmt(pct[k]) for k in ("p50", "p90", "p99"))),
            ("time above the overforce limit, s", summary["time_above_overforce_s"]),
            ("alerts raised (re-analysis)", _kinds(summary["alerts_by_kind"])),
            ("alerts recorded in the logs", _kinds(summary["recorded_alerts_by_kind"]))]
    rows += [(f"median modulus, {html.escape(k)}, kPa", v)
             for k, v in summary["median_modulus_kpa_by_class"].items()]
    spot = summary["stiffest_spot"]
    if spot is not None:
        rows.append(("stiffest spot", f"{_fmt(spot['modulus_kpa'], 1)} kPa "
                     f"({html.escape(spot['flag'] or spot['class'] or '')}), contrast "
                     f"{_fmt(spot['contrast'])}, taxel ({spot['row']}, {spot['col']}) of "
                     f"{html.escape(Path(spot['path']).name)}"))
    parts += [f"<tr><th>{k}</th><td>{v if isinstance(v, str) else _fmt(v)}</td></tr>"
              for k, v in rows]
    parts.append("</table>")
    if ok:
        parts.append(_img(plots.distributions_png(sessions), "distributions across the study"))
    parts += ["<h2>Sessions</h2>", "<table><tr><th class='path'>log</th><th>duration, s</th>"
              "<th>frames</th><th>lost</th><th>peak force, N</th><th>p95, N</th>"
              "<th>above limit, s</th><th>alerts</th><th>stiffest, kPa</th><th>contrast</th></tr>"]
    for s in sessions:
        name = html.escape(s["path"])
        if not s.get("ok"):
            parts.append(f"<tr class='failed'><td class='path'>{name}</td>"
                         f"<td colspan='9' class='path'>failed: {html.escape(s['error'])}</td></tr>")
            continue
        sp = s["stiffest_spot"] or {}
        parts.append(
            f"<tr><td class='path'>{name}</td><td>{_fmt(s['duration_s'])}</td>"
            f"<td>{s['frames']}</td><td>{s['lost_frames']}</td>"
            f"<td>{_fmt(s['max_grasp_force_n'])}</td>"
            f"<td>{_fmt(s['grasp_force_percentiles_n']['p95'])}</td>"
            f"<td>{_fmt(s['time_above_overforce_s'])}</td><td>{_kinds(s['alerts_by_kind'])}</td>"
            f"<td>{_fmt(sp.get('modulus_kpa'), 1) if sp.get('modulus_kpa') is not None else html.escape(sp.get('flag') or '-')}</td>"
            f"<td>{_fmt(sp.get('contrast'))}</td></tr>")
    parts.append("</table>")
    for k, s in enumerate(sessions):
        parts.append(f"<h3>{html.escape(s['path'])}</h3>")
        if s.get("ok"):
            parts.append(f"<p>{html.escape(s['started_utc'])}, {html.escape(s['source'])}; "
                         f"calibration {html.escape(s['calibration'])}, device file "
                         f"{html.escape(s['device_file'])}</p>")
            parts.append(_img(plots.session_png(s), f"session {s['path']}"))
        else:
            parts.append(f"<p class='failed'>failed: {html.escape(s['error'])}</p>")
        if progress is not None:
            progress((k + 1) / len(sessions))
    parts.append("</body></html>\n")
    return "".join(parts)


def write_report(path: str | os.PathLike[str], text: str) -> None:
    """Write the report through a temporary file, so a failed write leaves no half report."""
    target = Path(path)
    part = target.with_name(target.name + ".part")
    part.write_text(text, encoding="utf-8")
    os.replace(part, target)
