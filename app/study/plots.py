"""The study report's pictures, drawn with matplotlib's Agg canvas (no pyplot, no GUI) as PNG bytes.

Per session: grasp force over time with the overforce limit, the alerts on a
timeline under it (raised to cleared, one row per kind; markers as
triangles), and the per-taxel median modulus drawn as the jaw's grid (rows
along the jaw, row 0 at the tip, colours as the window's colour-by-modulus
mode). For the study: the distributions across sessions.
"""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np

from app.palette import FLAG_RGB, MODULUS_RANGE_KPA, viridis
from app.study.session import PLOT_KEY
from feedback.types import Flag

FLAG_BY_TEXT = {f.text: f for f in Flag if f != Flag.OK}
MAX_LINE_POINTS = 4000


def _figure(width_in: float, height_in: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def _modulus_rgb(modulus_kpa: np.ndarray) -> np.ndarray:
    lo, hi = np.log10(MODULUS_RANGE_KPA)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.log10(modulus_kpa) - lo) / (hi - lo)
    return viridis(np.nan_to_num(t))


def _colormap():
    from matplotlib.colors import ListedColormap

    return ListedColormap(viridis(np.linspace(0.0, 1.0, 256)))


def envelope(t: np.ndarray, y: np.ndarray, points: int = MAX_LINE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """A long series cut to about ``points`` points that keep every bin's minimum and maximum,
    so that a one-hour log's peaks still show in a picture a thousand pixels wide."""
    if len(t) <= points:
        return t, y
    bins = points // 2
    edges = np.linspace(0, len(t), bins + 1).astype(np.int64)
    keep = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        seg = y[a:b]
        if not np.isfinite(seg).any():
            keep.append(a)
            continue
        lo, hi = a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))
        keep.extend(sorted({lo, hi}))
    idx = np.asarray(keep)
    return t[idx], y[idx]


def session_png(s: dict[str, Any]) -> bytes:
    """Force over time, alerts on a timeline and the median map of one session."""
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Patch, Rectangle

    data = s[PLOT_KEY]
    fig = _figure(11.0, 3.8)
    grid = fig.add_gridspec(2, 2, width_ratios=[2.3, 1.0], height_ratios=[3.0, 1.2])
    ax_f = fig.add_subplot(grid[0, 0])
    ax_a = fig.add_subplot(grid[1, 0], sharex=ax_f)
    ax_m = fig.add_subplot(grid[:, 1])

    t, f = envelope(np.asarray(data["map_time_s"], float), np.asarray(data["grasp_force_n"], float))
    ax_f.plot(t, f, lw=0.8, color="#2a6f97", label="grasp force")
    ax_f.axhline(s["overforce_limit_n"], color="#c0392b", ls="--", lw=1.0,
                 label=f"overforce limit {s['overforce_limit_n']:g} N")
    ax_f.set_ylabel("grasp force, N")
    ax_f.legend(loc="upper right", fontsize=7)
    ax_f.tick_params(labelbottom=False)
    ax_f.set_xlim(0.0, max(s["duration_s"], 1e-3))

    kinds = sorted({k for _t, k, _a in data["alerts"]})
    end = s["duration_s"]
    for row, kind in enumerate(kinds):
        spans, raised = [], None
        for time_s, k, active in data["alerts"]:
            if k != kind or time_s is None:
                continue
            if active and raised is None:
                raised = time_s
            elif not active and raised is not None:
                spans.append((raised, max(time_s - raised, end * 2e-3)))
                raised = None
        if raised is not None:
            spans.append((raised, max(end - raised, end * 2e-3)))
        ax_a.broken_barh(spans, (row - 0.35, 0.7), color="#c0392b")
    marker_row = len(kinds)
    marks = [m[0] for m in data["markers"] if m[0] is not None]
    if marks:
        ax_a.plot(marks, [marker_row] * len(marks), "v", color="#333333", ms=6)
    labels = kinds + (["markers"] if marks else [])
    ax_a.set_yticks(range(len(labels)), labels, fontsize=7)
    ax_a.set_ylim(-0.7, max(len(labels), 1) - 0.3)
    if not labels:
        ax_a.text(0.5, 0.5, "no alerts, no markers", transform=ax_a.transAxes, ha="center",
                  va="center", fontsize=8, color="#666666")
        ax_a.set_yticks([])
    ax_a.set_xlabel("time since the first frame, s")

    rows, cols, pitch = s["rows"], s["cols"], s["pitch_mm"]
    modulus = np.full((rows, cols), np.nan)
    rgb = np.zeros((rows, cols, 3))
    for r, c, m, flag, _klass in data["taxels"]:
        if m is not None:
            modulus[r, c] = m
        else:
            rgb[r, c] = FLAG_RGB[FLAG_BY_TEXT.get(flag, Flag.NO_READING)]
    ok = np.isfinite(modulus)
    rgb[ok] = _modulus_rgb(modulus[ok])
    # the jaw seen from above: rows along it (x, row 0 at the tip on the left), columns across
    ax_m.imshow(np.transpose(rgb, (1, 0, 2)), origin="lower", interpolation="nearest",
                extent=(0, rows * pitch, 0, cols * pitch))
    for x in range(rows + 1):
        ax_m.axvline(x * pitch, color="white", lw=0.4)
    for y in range(cols + 1):
        ax_m.axhline(y * pitch, color="white", lw=0.4)
    spot = s["stiffest_spot"]
    if spot is not None:
        ax_m.add_patch(Rectangle((spot["row"] * pitch, spot["col"] * pitch), pitch, pitch,
                                 fill=False, edgecolor="#e74c3c", lw=2.0))
    ax_m.set_xlabel("along the jaw, mm (row 0 at the tip)")
    ax_m.set_ylabel("across, mm")
    ax_m.set_title("median modulus per taxel", fontsize=9)
    from matplotlib.cm import ScalarMappable

    bar = fig.colorbar(ScalarMappable(norm=LogNorm(*MODULUS_RANGE_KPA), cmap=_colormap()),
                       ax=ax_m, orientation="vertical", fraction=0.05, pad=0.02)
    bar.set_label("kPa (log scale)", fontsize=7)
    bar.ax.tick_params(labelsize=7)
    handles = [Patch(facecolor=FLAG_RGB[f], edgecolor="#888888", label=f.text) for f in FLAG_RGB]
    handles.append(Patch(fill=False, edgecolor="#e74c3c", label="stiffest spot"))
    ax_m.legend(handles=handles, fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.3),
                ncol=2, frameon=False)
    return _png(fig)


def distributions_png(sessions: list[dict[str, Any]]) -> bytes:
    """Across the study: pooled grasp force, peak force per session, moduli per class, contrasts."""
    ok = [s for s in sessions if s.get("ok")]
    fig = _figure(11.0, 6.0)
    axes = fig.subplots(2, 2)
    pooled = np.concatenate([np.asarray(s[PLOT_KEY]["grasp_force_n"], float) for s in ok]) \
        if ok else np.zeros(0)
    pooled = pooled[np.isfinite(pooled)]
    limit = ok[0]["overforce_limit_n"] if ok else math.nan
    ax = axes[0, 0]
    if pooled.size:
        ax.hist(pooled, bins=60, color="#2a6f97")
    ax.axvline(limit, color="#c0392b", ls="--", lw=1.0)
    ax.set_xlabel("grasp force, N (every pipeline window of every session)")
    ax.set_ylabel("windows")
    ax = axes[0, 1]
    peaks = [s["max_grasp_force_n"] for s in ok]
    if peaks:
        ax.hist(peaks, bins=max(5, min(40, len(peaks))), color="#2a6f97")
    ax.axvline(limit, color="#c0392b", ls="--", lw=1.0)
    ax.set_xlabel("peak grasp force per session, N")
    ax.set_ylabel("sessions")
    ax = axes[1, 0]
    names = list(ok[0]["median_modulus_kpa_by_class"]) if ok else []
    per_class = [[s["median_modulus_kpa_by_class"][n] for s in ok
                  if s["median_modulus_kpa_by_class"].get(n) is not None] for n in names]
    for k, values in enumerate(per_class):
        jitter = np.linspace(-0.15, 0.15, len(values)) if len(values) > 1 else [0.0]
        ax.plot(np.full(len(values), k) + jitter, values, "o", ms=4, alpha=0.7,
                color=viridis(np.array([0.12 + 0.8 * k / max(len(names) - 1, 1)]))[0])
    ax.set_xticks(range(len(names)), names)
    readings = any(v > 0 for values in per_class for v in values)
    if readings:
        ax.set_yscale("log")
    else:  # no session read a modulus (too short, no contact): an empty linear axis, said so
        ax.text(0.5, 0.5, "no readings", transform=ax.transAxes, ha="center", va="center", color="#888")
    ax.set_ylabel("median modulus per session, kPa")
    ax.set_xlabel("softness class")
    ax = axes[1, 1]
    contrasts = [s["stiffest_spot"]["contrast"] for s in ok
                 if s["stiffest_spot"] and s["stiffest_spot"]["contrast"] is not None]
    if contrasts:
        ax.hist(contrasts, bins=max(5, min(40, len(contrasts))), color="#6c5b7b")
    ax.set_xlabel("stiffest spot / background modulus per session")
    ax.set_ylabel("sessions")
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    for ax in (axes[0, 0], axes[0, 1], axes[1, 1]):
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if readings:
        axes[1, 0].yaxis.set_major_formatter(ScalarFormatter())
        axes[1, 0].yaxis.set_minor_formatter(ScalarFormatter())
        axes[1, 0].tick_params(axis="y", which="minor", labelsize=7)
    return _png(fig)
