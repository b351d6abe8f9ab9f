"""The tissue's thickness for the inversion: the jaw gap where the jaw touched it, or the device's nominal.

The model's lam = E T_c/(E_c T) takes the tissue's unloaded thickness. The jaw
gap falls as the grasp squeezes, so the thickness is the gap at the moment the
jaw touched the tissue, resolved to the frame: the last frame whose jaw force
(the sum over the taxels' quasi-static total force, frame by frame) was less
than ``TOUCH_N`` above its resting level before the force rose ``ONSET_N`` above
it and stayed there ``ONSET_FRAMES`` frames (a squeeze, not a noise spike). The
resting level is the mean of the last ``REST_FRAMES`` frames that were not rising
while the jaw was open: the jaw's force is rebuilt from the films' changes, so
it is known up to a constant (a load held when the stream began, a release the
films saw only in part) and drifts slowly with an unlearnt ADC offset. The squeeze lasts until the
force has been back within ``RELEASE_N`` of the resting level, or below
``RELEASE_FRACTION`` of the squeeze's peak, for ``RELEASE_FRAMES`` frames; out of a
squeeze the thickness follows the gap (no reading needs it then). Without any gap (a device that sends
no JAW packets) it is the device file's nominal thickness with its stated
uncertainty, and the map says so ("thickness assumed 3.0 +- 1.0 mm").

Limits: a stream that starts with the jaw already closed never sees the touch
(the films cannot know a load they never saw change), so the thickness is then
the squeezed gap, too thin; at the touch threshold the tissue is already squeezed
by TOUCH_N over its stiffness (about 1 % for 5 kPa tissue on the 16 x 8 face).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GAP_SD_MM = 0.05  # a jaw encoder's standard uncertainty (50 um) unless the device file says: the measured thickness's
TOUCH_N = 0.005  # jaw force over rest below which the jaw is not yet touching (about 2.5 sd of its noise)
ONSET_N = 0.02  # jaw force over rest that, held ONSET_FRAMES frames, starts a squeeze
ONSET_FRAMES = 5
RELEASE_N = 0.01  # within this of rest (or RELEASE_FRACTION of the peak) for RELEASE_FRAMES: released
RELEASE_FRACTION = 0.02
RELEASE_FRAMES = 50
REST_FRAMES = 50  # the resting level: the mean of the last 50 quiet frames (50 ms at 1 kHz)


@dataclass(frozen=True)
class Thickness:
    """What the pipeline inverts with: thickness (mm), its standard uncertainty, and whether measured."""

    mm: float
    sd_mm: float
    measured: bool
    gap_mm: float = math.nan  # the newest jaw gap (NaN: none)

    def describe(self) -> str:
        how = "measured" if self.measured else "assumed"
        digits = 2 if self.sd_mm < 0.1 else 1
        return f"thickness {how} {self.mm:.{digits}f} +- {self.sd_mm:.{digits}f} mm"

    def as_dict(self) -> dict:
        gap = None if math.isnan(self.gap_mm) else self.gap_mm
        return {"mm": self.mm, "sd_mm": self.sd_mm, "measured": self.measured, "gap_mm": gap,
                "text": self.describe()}


def _runs(flags: np.ndarray, carried: int) -> np.ndarray:
    """Length of the run of True ending at each element (a run carried in from before counts on)."""
    idx = np.arange(flags.size)
    last_false = np.maximum.accumulate(np.where(flags, -1, idx))
    return np.where(last_false < 0, idx + 1 + carried, idx - last_false)


class ThicknessTracker:
    """Follows the jaw gap and force frame by frame; ``update`` gives the thickness at each hop's end."""

    def __init__(self, nominal_mm: float, nominal_sd_mm: float, gap_sd_mm: float = GAP_SD_MM) -> None:
        self.nominal = Thickness(float(nominal_mm), float(nominal_sd_mm), False)
        self.gap_sd_mm = float(gap_sd_mm)
        self.reset()

    def reset(self) -> None:
        self._gap = math.nan  # the newest finite gap
        self._touch_gap = math.nan  # the gap at the last frame below TOUCH_N (while not squeezing)
        self._squeeze_mm = math.nan  # the thickness of the squeeze in progress (NaN: none)
        self._run = 0  # frames in a row above ONSET_N (not squeezing) or below RELEASE_N (squeezing)
        self._rest_n = math.nan  # the jaw force's resting level (N): the mean of ``_quiet``
        self._quiet = np.empty(0)  # the last REST_FRAMES forces of frames that were not rising
        self._peak_n = 0.0  # the squeeze's largest force over rest
        self.current = self.nominal

    def update(self, jaw_force_n: np.ndarray, gaps_mm: np.ndarray) -> list[Thickness]:
        """Per hop ``(k, hop)`` frames of jaw force and gap (NaN: none): the thickness at each hop's end.

        Stretches of hops in which nothing starts or ends a squeeze are taken at once
        (``_squeezing``, ``_open``, ``_gapless``); a hop where something does is taken
        frame by frame (``_frames``). Both give the same answers to the bit.
        """
        force = np.asarray(jaw_force_n, dtype=float)
        gap = np.asarray(gaps_mm, dtype=float)
        if force.shape != gap.shape:
            raise ValueError(f"jaw force {force.shape} and gaps {gap.shape} differ")
        k = force.shape[0]
        out: list[Thickness] = []
        h = 0
        while h < k:
            done = 0
            if not math.isnan(self._rest_n):
                f, g = force[h:], gap[h:]
                if not math.isnan(self._squeeze_mm):
                    done = self._squeezing(f, g, out)
                else:
                    done = self._gapless(f, g, out) or self._open(f, g, out)
            if not done:
                self._frames(force[h], gap[h])
                out.append(self._at(self._gap, self._squeeze_mm, out))
                done = 1
            h += done
        self.current = out[-1] if out else self.current
        return out

    # ------------------------------------------------------------ stretches of hops, at once

    def _at(self, gap: float, squeeze_mm: float, out: list[Thickness]) -> Thickness:
        """``_now`` for a newest gap and squeeze; the previous hop's object again if it is the same."""
        if math.isnan(gap):
            t = self.nominal
        else:
            mm = gap if math.isnan(squeeze_mm) else squeeze_mm
            prev = out[-1] if out else self.current
            if prev.measured and prev.mm == mm and prev.gap_mm == gap:
                return prev
            t = Thickness(mm, self.gap_sd_mm, True, gap)
        return t

    def _gaps_at_ends(self, ok: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The newest known gap at the end of each hop of ``ok``/``g`` ``(j, hop)`` (from ``_gap`` before)."""
        j, hop = ok.shape
        last = np.maximum.accumulate(np.where(ok.ravel(), np.arange(j * hop), -1))[hop - 1::hop]
        return np.where(last >= 0, g.ravel()[np.maximum(last, 0)], self._gap)

    def _emit(self, ends: np.ndarray, squeeze_mm: float, out: list[Thickness]) -> None:
        for gap in ends.tolist():
            out.append(self._at(gap, squeeze_mm, out))

    def _squeezing(self, force: np.ndarray, gap: np.ndarray, out: list[Thickness]) -> int:
        """Hops in a squeeze before the hop that releases it: how many were taken (0: the first releases)."""
        m, hop = force.shape
        f = force - self._rest_n
        peak = np.fmax.accumulate(np.concatenate([[self._peak_n], f.max(axis=1)]))[1:]  # max(peak, hop's max)
        below = f < np.maximum(RELEASE_N, RELEASE_FRACTION * peak)[:, None]
        run = _runs(below.ravel(), self._run)
        hit = np.flatnonzero(run >= RELEASE_FRAMES)
        j = int(hit[0]) // hop if hit.size else m
        if j == 0:
            return 0
        ok = np.isfinite(gap[:j]) & (gap[:j] > 0)
        ends = self._gaps_at_ends(ok, gap[:j])
        self._peak_n = float(peak[j - 1])
        self._run = int(run[j * hop - 1])
        self._gap = float(ends[-1])
        self._emit(ends, self._squeeze_mm, out)
        return j

    def _gapless(self, force: np.ndarray, gap: np.ndarray, out: list[Thickness]) -> int:
        """Open-jaw hops with no gap to start a squeeze with and no frame at rest (a device without a jaw
        encoder, or before its first gap, holding a grasp): onsets then only restart the run count."""
        if not math.isnan(self._touch_gap):
            return 0
        m, hop = force.shape
        f = force - self._rest_n
        ok = np.isfinite(gap) & (gap > 0)
        stop = np.flatnonzero((f < TOUCH_N).any(axis=1) | ok.any(axis=1))
        j = int(stop[0]) if stop.size else m
        if j == 0:
            return 0
        run = _runs((f[:j] >= ONSET_N).ravel(), self._run)  # without the restarts at each onset
        if run.max() >= ONSET_FRAMES:
            self._peak_n = 0.0
        self._run = int(run[-1]) % ONSET_FRAMES
        out.extend([self._at(self._gap, math.nan, out)] * j)
        return j

    def _open(self, force: np.ndarray, gap: np.ndarray, out: list[Thickness]) -> int:
        """Open-jaw hops before the first onset: the resting level follows each hop's quiet frames.

        Each hop's quiet frames depend on the level the hops before it left, so the
        levels are guessed, the quiet frames found with them, the levels recomputed
        from those, until they agree: the hops over which they agree are the ones
        frame by frame would give (each step is the same arithmetic as there).
        """
        m, hop = force.shape
        rest = np.full(m + 1, self._rest_n)  # the level each hop starts with (and the one after the last)
        for attempt in range(4):
            f = force - rest[:m, None]
            quiet = f < TOUCH_N
            new = self._levels(force, quiet, rest[0])
            differ = np.flatnonzero(new != rest)
            # hops before the first level that differs had their quiet frames found with the right level
            j = min(m, int(differ[0])) if differ.size else m
            if not differ.size or attempt == 3:
                break
            rest = new
        run = _runs((f[:j] >= ONSET_N).ravel(), self._run)
        hit = np.flatnonzero(run >= ONSET_FRAMES)
        if hit.size:
            j = int(hit[0]) // hop
        if j <= 0:
            return 0
        q, fj = quiet[:j], force[:j]
        self._quiet = np.concatenate([self._quiet, fj[q]])[-REST_FRAMES:]
        self._rest_n = float(new[j])
        self._run = int(run[j * hop - 1])
        ok = np.isfinite(gap[:j]) & (gap[:j] > 0)
        touch = np.flatnonzero((q & ok).ravel())
        if touch.size:
            self._touch_gap = float(gap[:j].ravel()[touch[-1]])
        ends = self._gaps_at_ends(ok, gap[:j])
        self._gap = float(ends[-1])
        self._emit(ends, math.nan, out)
        return j

    def _levels(self, force: np.ndarray, quiet: np.ndarray, start: float) -> np.ndarray:
        """The resting level each hop starts with (``(m + 1,)``), given each hop's quiet frames."""
        m = force.shape[0]
        buf = np.concatenate([self._quiet, force[quiet]])
        end = self._quiet.size + np.cumsum(quiet.sum(axis=1))  # the buffer's length after each hop
        level = np.empty(m + 1)
        level[0] = start
        full = end >= REST_FRAMES
        means = np.full(m, np.nan)
        if full.any():
            windows = np.lib.stride_tricks.sliding_window_view(buf, REST_FRAMES) if buf.size >= REST_FRAMES \
                else None
            means[full] = windows[end[full] - REST_FRAMES].mean(axis=1)
        for i in np.flatnonzero(~full & (end > 0)).tolist():  # a buffer still filling (a new stream)
            means[i] = buf[:end[i]].mean()
        has = quiet.any(axis=1)
        # a hop without quiet frames keeps the level it started with
        idx = np.maximum.accumulate(np.where(has, np.arange(1, m + 1), 0))
        level[1:] = np.where(idx > 0, means[np.maximum(idx, 1) - 1], start)
        return level

    def _frames(self, force: np.ndarray, gap: np.ndarray) -> None:
        known = np.isfinite(gap) & (gap > 0)
        if math.isnan(self._rest_n):
            self._rest_n = float(np.median(force))
        start = 0
        while start < force.size:
            f, g, ok = force[start:] - self._rest_n, gap[start:], known[start:]
            if math.isnan(self._squeeze_mm):
                quiet = f < TOUCH_N  # the resting level follows frames that are not rising
                if quiet.any():
                    self._quiet = np.concatenate([self._quiet, force[start:][quiet]])[-REST_FRAMES:]
                    self._rest_n = float(self._quiet.mean())
                run = _runs(f >= ONSET_N, self._run)
                hit = np.flatnonzero(run >= ONSET_FRAMES)
                stop = hit[0] + 1 if hit.size else f.size
                onset_at = stop - 1 - (ONSET_FRAMES - 1) if hit.size else stop  # the run's first frame
                # the last gap below the touch threshold before the run (from earlier hops if none here)
                before = np.flatnonzero((f[:max(onset_at, 0)] < TOUCH_N) & ok[:max(onset_at, 0)])
                if before.size:
                    self._touch_gap = float(g[before[-1]])
                if hit.size:
                    self._squeeze_mm = self._touch_gap
                    if math.isnan(self._squeeze_mm):  # no gap below the touch threshold: the first one known
                        first = np.flatnonzero(ok[:stop])
                        self._squeeze_mm = float(g[first[0]]) if first.size else math.nan
                    self._run = 0
                    self._peak_n = 0.0
                else:
                    self._run = int(run[-1])
            else:
                self._peak_n = max(self._peak_n, float(f.max()))
                run = _runs(f < max(RELEASE_N, RELEASE_FRACTION * self._peak_n), self._run)
                hit = np.flatnonzero(run >= RELEASE_FRAMES)
                stop = hit[0] + 1 if hit.size else f.size
                if hit.size:
                    self._squeeze_mm = math.nan
                    self._touch_gap = math.nan
                    self._run = 0
                else:
                    self._run = int(run[-1])
            seen = np.flatnonzero(ok[:stop])
            if seen.size:
                self._gap = float(g[seen[-1]])
            start += stop

    def _now(self) -> Thickness:
        if math.isnan(self._gap):
            return self.nominal
        if math.isnan(self._squeeze_mm):
            return Thickness(self._gap, self.gap_sd_mm, True, self._gap)
        return Thickness(self._squeeze_mm, self.gap_sd_mm, True, self._gap)
