"""The pipeline's signal stage: frames in, closed hops out (steps 1-4 of ``feedback.pipeline``).

Frames wait until their hop is complete; each hop is reduced to exact integer
sums; the window regression of rigid against total film force, its quality
gate, the quasi-static force (the amplifier's high-pass inverted in closed form
per hop, with drift control), contact and tare run on those sums. The map stage
(``Pipeline``) turns the closed hops into ``TactileMap``s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from feedback.adaptive_window import AdaptiveWindow, taxels_at_a_time
from feedback.device_config import DeviceConfig
from feedback.health_drift import DriftCompensation
from feedback.pipeline_settings import PipelineSettings

# Slots of the per-hop integer sums, in counts (x = total film, y = rigid film):
# the first _K go into the window ring (regression), the last _Q feed the
# quasi-static reconstruction (held counts h and their within-hop moments).
_N, _SX, _SY, _SXX, _SXY, _SYY, _BAD = range(7)
_K = 7
_S1R, _S1T, _S0R, _S0T = range(_K, _K + 4)
_Q = 4
_TAXELS_AT_A_TIME = 512  # the window regression's arrays, a few hundred taxels at a time (for 40 hops; more for fewer)
_CHUNK_VALUES = 1 << 18  # float64 counts converted and summed at a time (hops of whole frames, 2 MB)


@dataclass(frozen=True, eq=False)
class ClosedHops:
    """What k closed hops hand to the map stage (arrays ``(k, ...)``)."""

    times_s: np.ndarray  # each hop's last-frame times, as the frames carried them ((k,) or (k, m))
    forces: np.ndarray  # (k, 2, rows, cols) quasi-static N, rigid and total film
    grasp_n: np.ndarray
    contact: np.ndarray
    latched: np.ndarray
    invalid: np.ndarray
    slope: np.ndarray
    se: np.ndarray
    r2: np.ndarray
    amplitude_n: np.ndarray
    gate: np.ndarray
    jaw_force_n: np.ndarray  # (k, hop) the jaw's total force at each frame, up to a constant (N; no leak)
    jaw_gap_mm: np.ndarray  # (k, hop) the jaw gap at each frame (NaN: none reported)
    window_full: np.ndarray  # (k, rows, cols) the taxel's window holds its minimum (else it is filling)
    # For the sensor-health checks (feedback/health.py), per hop, film and taxel (k, 2, taxels):
    # the sum of squared third differences of the counts within the hop (counts^2; its noise, NaN
    # for hops under 4 frames) and the mean count (the film's level: its offset out of contact).
    d3_counts2: np.ndarray | None = None
    mean_counts: np.ndarray | None = None
    # (k, 2, taxels) the drift compensation's offsets the hop was reconstructed with (counts; None: none)
    drift_offset_counts: np.ndarray | None = None
    drift_unfollowed: np.ndarray | None = None  # (k, 2, taxels) bool: a drift faster than it follows


class ForceWindow:
    """Per-hop sums, window regression, quasi-static force, contact and tare of one device's stream.

    Takes frames as counts ``(n, taxels, 2)`` (channel 0 rigid, 1 total), as a
    device lays them out, with their times and a validity mask; not thread-safe.
    """

    def __init__(self, device: DeviceConfig, settings: PipelineSettings) -> None:
        self.device = device
        self.settings = settings
        self._hop, self._hops = self.settings.frames(device.sample_rate_hz)
        if self._hop * self._hops < 10:
            raise InvalidValueError(
                f"pipeline setting window_s = {self.settings.window_s:g} s holds fewer than 10 "
                f"frames at {device.sample_rate_hz:g} Hz; a slope needs more")
        npc = device.newtons_per_count  # (rows, cols, films)
        tau_s = device.tau_per_film_s
        if device.force_only:
            # a force-only device's one film stands in for both channels (the pipeline hands it in twice
            # and reads no ratio): the total force, its contact and its reconstruction are that film's
            npc, tau_s = np.repeat(npc, 2, axis=-1), np.repeat(tau_s, 2, axis=-1)
        self._npc_r = npc[..., 0]
        self._npc_t = npc[..., 1]
        # per taxel, kept: counts -> N of both films (2, taxels), of the total film, and counts slope -> N slope
        self._npc = np.stack([self._npc_r.ravel(), self._npc_t.ravel()])
        self._npc_t_flat = self._npc_t.ravel()
        self._slope_scale = (self._npc_r / self._npc_t).ravel()
        self._full_scale_total_n = 32767.0 * self._npc_t
        # dt / tau of each film's amplifier, (2, taxels): the file's, or an equilibration's own (0: DC coupled)
        self._a = np.moveaxis(1.0 / (tau_s * device.sample_rate_hz), -1, 0).reshape(2, -1)
        self._rho_hop = math.exp(-self._hop / (self.settings.leak_s * device.sample_rate_hz))
        self._hop_weights = np.stack([np.ones(self._hop), np.arange(self._hop, dtype=np.float64)])
        # per frame, the jaw's total films weighted to newtons, and by dt/tau
        self._jaw_weights = np.stack([self._npc_t.ravel(), self._npc_t.ravel() * self._a[1]], axis=1)
        self._jaw_offset_weights = self._npc_t.ravel() * self._a[1]
        # a drift offset's share of a hop's mean and end force (counts per count, (2, taxels))
        self._mean_per_offset = self._a * (self._hop + 1) / 2.0
        self._end_per_offset = self._a * self._hop
        self._drift = DriftCompensation(device.rows, device.cols, self._npc, self._hop / device.sample_rate_hz,
                                        settings.health, force_only=device.force_only)
        self._buf: np.ndarray | None = None  # the signal stage's float64 frames, a few hops at a time
        self.reset()

    @property
    def hop_frames(self) -> int:
        return self._hop

    @property
    def window_frames(self) -> int:
        return self._hop * self._hops

    def reset(self) -> None:
        """Forget all history (a new stream)."""
        shape = (self.device.rows, self.device.cols)
        taxels = self.device.rows * self.device.cols
        self._shape = shape
        self._windows = AdaptiveWindow(self._hops, self.settings.min_window_hops(self.device.sample_rate_hz),
                                       taxels, self.settings.change_z, self.settings.change_rel,
                                       self.settings.min_amplitude_n / self._npc_t.ravel())
        self._pending: list[tuple] = []  # (counts, times, valid, gaps) of the open hop's frames
        # Quasi-static reconstruction, in counts, per channel (0 rigid, 1 total).
        self._offset = np.zeros((2, taxels))  # ADC offset (counts), set at tare
        self._q = np.zeros((2, taxels))  # reconstructed force after the last hop
        self._last_held = np.zeros((2, taxels))  # last valid count of the stream
        self._hop_end_held = np.zeros((2, taxels))  # ... at the last hop end
        self._latched = np.zeros(taxels, dtype=bool)
        self._unloading = np.zeros(taxels, dtype=bool)  # unloading a load from before the stream
        self._contact = np.zeros(shape, dtype=bool)
        self._jaw_force = 0.0  # the jaw's running force (N), and its total films' last held sum
        self._jaw_last = 0.0
        self._quiet_hops = 0
        self._hops_since_tare = 0
        self._tare_pending = False
        self._drift.reset()
        self.tares = 0  # zeroings of the reconstruction (asked for, or automatic), and of those
        self.offset_tares = 0  # the ones that re-read the ADC offsets (after offset_settle_tau of quiet)

    def tare(self) -> None:
        """Zero every taxel at the next hop boundary."""
        self._tare_pending = True

    def restart(self) -> None:
        """Start the window afresh (after a loss of the source); the reconstruction carries on."""
        self._windows.reset()
        self._pending = []

    def push(self, counts: np.ndarray, times_s: np.ndarray, valid: np.ndarray | None,
             gaps_mm: np.ndarray | None = None) -> ClosedHops | None:
        """Feed consecutive frames (and their jaw gaps, if any); returns the hops they complete (None if none).

        ``counts`` ``(n, taxels, 2)`` (channel 0 rigid, 1 total), integers or
        integer-valued floats, as the device lays them out; ``valid`` ``(n, taxels)`` or None.
        """
        n_new = counts.shape[0]
        if gaps_mm is None:
            gaps_mm = np.full(n_new, np.nan)
        # Frames wait until their hop is complete, so every hop is summed in one piece.
        pending, self._pending = self._pending, []
        waiting: tuple[np.ndarray, ...] = ()  # the open hop's frames
        if pending:
            waiting, pt, pv, pg = zip(*pending, strict=True)
            if valid is not None or any(v is not None for v in pv):
                ones = [np.ones(c.shape[:2], dtype=bool) if v is None else v
                        for c, v in zip((*waiting, counts), (*pv, valid), strict=True)]
                valid = np.concatenate(ones)
            times_s = np.concatenate((*pt, times_s))
            gaps_mm = np.concatenate((*pg, gaps_mm))
        w = sum(c.shape[0] for c in waiting)  # < hop
        n = w + n_new
        hop = self._hop
        k = n // hop  # hops completed now
        m = k * hop
        if m < n:
            # a copy: the caller may reuse its buffer for the next block
            rest = (*waiting, counts) if k == 0 else (counts[m - w:],)
            self._pending.append((np.concatenate(rest) if len(rest) > 1 else rest[0].copy(), times_s[m:],
                                  None if valid is None else valid[m:], gaps_mm[m:]))
        if k == 0:
            return None
        if valid is not None:
            valid = valid[:m]
            if valid.all():
                valid = None
        first = np.concatenate((*waiting, counts[:hop - w])) if w else None  # the first hop, if it straddles
        hop_sums, last, jaw_counts, d3, level = self._sum_hops(first, counts[hop - w if w else 0:m - w], k, valid)
        closed = self._close_hops(hop_sums, times_s[hop - 1:m:hop], last, jaw_counts.reshape(k, hop, 2),
                                  np.asarray(gaps_mm[:m], dtype=float).reshape(k, hop))
        return dataclasses.replace(closed, d3_counts2=d3, mean_counts=level)

    def _sum_hops(self, first: np.ndarray | None, counts: np.ndarray, k: int, valid: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hop sums ``(k, _K + _Q, taxels)``, held counts at each hop's end ``(k, 2, taxels)``, the
        jaw's weighted total counts per frame ``(k * hop, 2)``, each film's squared third differences and
        mean count ``(k, 2, taxels)`` of k hops: ``first`` (one hop, or None) then the hops of ``counts``.

        A few hops at a time (about 2 MB of float64), so each one's frames are converted
        and summed while they are in the cache.
        """
        hop = self._hop
        taxels = counts.shape[1]
        chunk = max(1, _CHUNK_VALUES // (hop * 2 * taxels))
        if self._buf is None or self._buf.shape[0] < min(k, chunk) * hop:
            self._buf = np.empty((min(k, chunk) * hop, 2, taxels))
        hop_sums = np.empty((k, _K + _Q, taxels))
        last = np.empty((k, 2, taxels))
        jaw = np.empty((k * hop, 2))
        d3 = np.full((k, 2, taxels), np.nan)
        level = np.empty((k, 2, taxels))
        offset = 0 if first is None else 1  # hops of ``counts`` start at this hop
        a = 0
        while a < k:
            b = a + 1 if a < offset else min(k, a + chunk)
            src = first if a < offset else counts[(a - offset) * hop:(b - offset) * hop]
            frames = (b - a) * hop
            buf = self._buf[:frames]
            buf[:, 0] = src[:, :, 0]
            buf[:, 1] = src[:, :, 1]
            self._sum_chunk(buf, None if valid is None else valid[a * hop:b * hop],
                            hop_sums[a:b], last[a:b], jaw[a * hop:b * hop], d3[a:b], level[a:b])
            a = b
        return hop_sums, last, jaw, d3, level

    def _sum_chunk(self, buf: np.ndarray, valid: np.ndarray | None, hop_sums: np.ndarray, last: np.ndarray,
                   jaw: np.ndarray, d3: np.ndarray, level: np.ndarray) -> None:
        """The sums of whole hops of float64 counts ``buf`` ``(frames, 2, taxels)``, into the given arrays."""
        hop = self._hop
        frames, _, taxels = buf.shape
        h = frames // hop
        rigid = buf[:, 0]
        total = buf[:, 1]
        if valid is None:
            held_r, held_t = rigid, total
            vr, vt = rigid, total
        else:
            # Invalid samples: left out of the regression; the integrator holds the last valid one.
            idx = np.where(valid, np.arange(frames)[:, None], -1)
            np.maximum.accumulate(idx, axis=0, out=idx)
            have = idx >= 0
            safe = np.maximum(idx, 0)
            held_r = np.where(have, np.take_along_axis(rigid, safe, 0), self._last_held[0])
            held_t = np.where(have, np.take_along_axis(total, safe, 0), self._last_held[1])
            vr = np.where(valid, rigid, 0.0)
            vt = np.where(valid, total, 0.0)
        shape3 = (h, hop, taxels)
        _hop_sums(vt.reshape(shape3), vr.reshape(shape3), held_t.reshape(shape3), held_r.reshape(shape3),
                  None if valid is None else valid.reshape(shape3), self._hop_weights, out=hop_sums)
        last[:, 0] = held_r[hop - 1::hop]
        last[:, 1] = held_t[hop - 1::hop]
        self._last_held = last[-1].copy()
        # the jaw's total films, weighted to newtons (and by dt/tau): what its force is rebuilt from
        np.matmul(held_t, self._jaw_weights, out=jaw)
        _film_health_sums(buf.reshape(h, hop, 2, taxels), d3, level)

    def _close_hops(self, hop_sums: np.ndarray, times_s: np.ndarray, last_held: np.ndarray,
                    jaw_counts: np.ndarray, gaps_mm: np.ndarray) -> ClosedHops:
        """Close k hops: window regression (vectorised), then force, contact and tare hop by hop."""
        st = self.settings
        k = hop_sums.shape[0]
        shape = self._shape
        # Window sums of each new hop over each taxel's window (exact: integer-valued floats);
        # ``full``: a full window, or one restarted at a change that holds its minimum
        sums, full = self._windows.push(hop_sums[:, :_K])
        w = sums.reshape(k, _K, *shape)
        slope, se, r2, amplitude, window_bad, quality, quiet = self._regression(sums, full)
        full = full.reshape(k, *shape)

        npc = self._npc
        taxels = npc.shape[1]
        forces = np.empty((k, 2, taxels))
        contact = np.empty((k, taxels), dtype=bool)
        latched = np.empty((k, taxels), dtype=bool)
        bad = hop_sums[:, _BAD] > 0
        was_contact = self._contact.ravel()
        jaw_offset = np.empty(k)  # per hop: the offsets' share of the (dt/tau) term
        any_bad = bad.any(axis=1).tolist()
        drift = self._drift
        drift_offsets = unfollowed = None  # (k, 2, taxels) once any offset is learnt
        terms, first = None, 0
        for j in range(k):
            if terms is None:  # (again after a tare that moved the offsets)
                terms, first = self._reconstruction_terms(hop_sums[j:], last_held[j:]), j
                offset_term = self._jaw_offset_weights @ self._offset[1]
            before, mean_a, mean_b, end_a, end_b = (t[j - first] for t in terms)
            jaw_offset[j] = offset_term
            if drift.active:
                if drift_offsets is None:
                    drift_offsets, unfollowed = np.zeros((k, 2, taxels)), np.zeros((k, 2, taxels), bool)
                drift_offsets[j], unfollowed[j] = drift.offset, drift.unfollowed
                jaw_offset[j] += self._jaw_offset_weights @ drift.offset[1]
            if any_bad[j]:
                self._latched |= bad[j]
            # Quasi-static force over the hop (counts), the inverse high-pass in closed form.
            base = self._q - before
            mean_q = base + mean_a + mean_b
            end_q = base + end_a + end_b
            if drift.active:  # the learnt offsets, subtracted from every frame of the hop
                mean_q -= self._mean_per_offset * drift.offset
                end_q -= self._end_per_offset * drift.offset
            self._hop_end_held = last_held[j]
            total = np.multiply(mean_q, npc, out=forces[j])[1]
            c = ((total >= st.contact_on_n) | (was_contact & (total >= st.contact_off_n))) & ~self._latched
            was_contact = c
            contact[j], latched[j] = c, self._latched
            drift.learn(mean_q, c, self._latched, np.count_nonzero(c))  # from the next hop on (never under a grasp)
            # Drift control: taxels out of contact relax to zero; a held force does not. No film
            # is ever pulled, so a taxel that reads a pull beyond a contact's force is unloading a
            # load the stream began under (it joined a closed jaw): from then until its next
            # contact it never goes below zero, so the next grasp reads in full. Noise never gets
            # there and relaxes as it is (clamping every taxel at zero would rectify the noise into
            # a force that creeps onto untouched taxels).
            q = np.where(c, end_q, self._rho_hop * end_q)
            self._unloading = (self._unloading | (q[1] * npc[1] < -st.contact_on_n)) & ~c
            self._q = np.where(self._unloading, np.maximum(q, 0.0), q) if self._unloading.any() else q
            self._auto_tare_check(bool(quiet[j]) and not c.any())
            if self._tare_pending:
                self._apply_tare(last_held[j], w[j])
                terms = None
        forces = forces.reshape(k, 2, *shape)
        contact = contact.reshape(k, *shape)
        latched = latched.reshape(k, *shape)
        self._contact = contact[-1].copy()
        shown = np.where(latched, self._full_scale_total_n, np.maximum(forces[:, 1], 0.0))
        grasp = shown.reshape(k, -1).sum(axis=1)
        gate = quality & contact
        invalid = latched | window_bad
        # The jaw's force frame by frame, the amplifier inverted on the sum of the taxels' total films:
        # F[n] = F[n-1] + (h[n] - h[n-1]) + (dt/tau)(h[n] - offset), in newtons. Its own running sum,
        # without the per-taxel leak out of contact (which would drift it after a release): exact up to
        # a constant (the load it started under) and a slow drift from an unlearnt ADC offset.
        held = jaw_counts[..., 0].ravel()
        steps = np.empty_like(held)  # np.diff(held, prepend=self._jaw_last), without its concatenation
        steps[0] = held[0] - self._jaw_last
        np.subtract(held[1:], held[:-1], out=steps[1:])
        steps += (jaw_counts[..., 1] - jaw_offset[:, None]).ravel()
        jaw_force = (self._jaw_force + np.cumsum(steps)).reshape(k, -1)
        self._jaw_last, self._jaw_force = float(jaw_counts[-1, -1, 0]), float(jaw_force[-1, -1])
        return ClosedHops(times_s, forces, grasp, contact, latched, invalid,
                          slope, se, r2, amplitude, gate, jaw_force, gaps_mm, full,
                          drift_offset_counts=drift_offsets, drift_unfollowed=unfollowed)

    def _regression(self, sums: np.ndarray, full: np.ndarray) -> tuple[np.ndarray, ...]:
        """Slope, SE, R^2, amplitude, window_bad, quality ``(k, rows, cols)`` and quiet ``(k,)`` from
        window sums ``(k, _K, taxels)``, a few hundred taxels at a time (their arrays stay in the cache)."""
        st = self.settings
        k, _, taxels = sums.shape
        npc_t = self._npc_t_flat
        scale = self._slope_scale  # counts slope -> newton slope
        slope, se, r2, amplitude = (np.empty((k, taxels)) for _ in range(4))
        window_bad, quality = np.empty((k, taxels), dtype=bool), np.empty((k, taxels), dtype=bool)
        quiet = np.ones(k, dtype=bool)
        per = taxels_at_a_time(k, _TAXELS_AT_A_TIME)
        for a in range(0, taxels, per):
            t = slice(a, min(taxels, a + per))
            w = sums[:, :, t]
            nv = w[:, _N]
            with np.errstate(invalid="ignore", divide="ignore"):
                sx, sy = w[:, _SX], w[:, _SY]
                sxx = w[:, _SXX] - sx * sx / nv
                sxy = w[:, _SXY] - sx * sy / nv
                syy = w[:, _SYY] - sy * sy / nv
                slope_counts = sxy / sxx
                resid = np.maximum(syy - slope_counts * sxy, 0.0)
                se_counts = np.sqrt(resid / (nv - 2) / sxx)
                r2[:, t] = sxy * sxy / (sxx * syy)
                amp = np.sqrt(np.maximum(sxx, 0.0) / nv) * npc_t[t]
                bad = w[:, _BAD] > 0
                quality[:, t] = ((nv > 2) & (sxx > 0) & np.isfinite(slope_counts) & ~bad
                                 & (amp >= st.min_amplitude_n) & (r2[:, t] >= st.min_r2) & full[:, t])
                quiet &= (np.where(bad, True, amp < st.quiet_amplitude_n) & full[:, t]).all(axis=1)
            np.multiply(slope_counts, scale[t], out=slope[:, t])
            np.multiply(se_counts, scale[t], out=se[:, t])
            amplitude[:, t], window_bad[:, t] = amp, bad
        shape = (k, *self._shape)
        return (slope.reshape(shape), se.reshape(shape), r2.reshape(shape), amplitude.reshape(shape),
                window_bad.reshape(shape), quality.reshape(shape), quiet)

    def _reconstruction_terms(self, hop_sums: np.ndarray, last_held: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per-hop terms of the inverse high-pass that do not depend on its running state.

        For hops ``(k, ...)`` at the current offsets: the held count before each
        hop, the two terms of the hop-mean force and the two of the hop-end force
        (kept apart so each hop adds them in the same order as ever).
        """
        h = self._hop
        s0 = hop_sums[:, _S0R:_S0T + 1] - h * self._offset
        s1 = hop_sums[:, _S1R:_S1T + 1] - (h * (h - 1) / 2) * self._offset
        before = np.concatenate([self._hop_end_held[None], last_held[:-1]]) - self._offset
        return (before, s0 / h, (self._a / h) * (h * s0 - s1), last_held - self._offset, self._a * s0)

    def _apply_tare(self, last_held: np.ndarray, window: np.ndarray | None = None) -> None:
        """Reconstruction to zero and faults cleared; ADC offsets re-read only once settled.

        The window mean of a film is its ADC offset only when the amplifier has
        forgotten every earlier change, i.e. after ``offset_settle_tau`` time
        constants without contact or signal; before that it still holds the tail
        of the last release, so offsets are left alone.
        """
        settled = self._quiet_hops * self._hop >= (
            self.settings.offset_settle_tau * self.device.tau_s * self.device.sample_rate_hz)
        if settled and window is not None:
            w = window.reshape(_K, -1)
            nv = w[_N]
            good = nv > 0
            with np.errstate(invalid="ignore", divide="ignore"):
                mean = np.stack([w[_SY] / nv, w[_SX] / nv])
            self._offset = np.where(good, mean, self._offset)
            self._drift.reset()  # the offsets read now hold the drift so far
            self.offset_tares += 1
        self.tares += 1
        self._q[...] = 0.0
        self._hop_end_held = last_held
        self._latched[...] = False
        self._tare_pending = False
        self._hops_since_tare = 0

    def _auto_tare_check(self, quiet: bool) -> None:
        """Tare after ``auto_tare_s`` without contact or dynamic signal, and again every ``auto_tare_s``."""
        self._quiet_hops = self._quiet_hops + 1 if quiet else 0
        self._hops_since_tare += 1
        need = self.settings.auto_tare_s * self.device.sample_rate_hz
        if quiet and min(self._quiet_hops, self._hops_since_tare) * self._hop >= need:
            self._tare_pending = True



def _film_health_sums(hops: np.ndarray, d3: np.ndarray, level: np.ndarray) -> None:
    """Each film's sum of squared third differences and mean count per hop, of counts ``(h, hop, 2, taxels)``.

    What the health checks read (feedback/health.py): the counts as read, valid or
    not (a film at its rail reads the rail); third differences cancel a hop's slow
    signal and leave its noise. Hops under 4 frames keep NaN.
    """
    np.mean(hops, axis=1, out=level)
    if hops.shape[1] >= 4:
        third = hops[:, 3:] - hops[:, :-3] + 3.0 * (hops[:, 1:-2] - hops[:, 2:-1])
        np.einsum("hmft,hmft->hft", third, third, out=d3)


def _hop_sums(vt, vr, ht, hr, valid, weights, out=None) -> np.ndarray:
    """Per-hop sums ``(h, _K + _Q, taxels)`` of frames ``(h, m, taxels)``; ``weights`` = (2, m) ones and positions.

    Counts are integers held in float64, and every sum stays far below 2**53,
    so the sums are exact: the same whatever order (or chopping) they are taken in.
    The plain and position-weighted sums are one matrix product per film (BLAS).
    """
    h, m, t = vt.shape
    if out is None:
        out = np.empty((h, _K + _Q, t))
    lin_t, lin_r = np.matmul(weights, vt), np.matmul(weights, vr)  # (h, 2, t)
    out[:, _SX] = lin_t[:, 0]
    out[:, _SY] = lin_r[:, 0]
    np.einsum("hft,hft->ht", vt, vt, out=out[:, _SXX])
    np.einsum("hft,hft->ht", vt, vr, out=out[:, _SXY])
    np.einsum("hft,hft->ht", vr, vr, out=out[:, _SYY])
    if valid is None:  # the held counts are the counts
        held_t, held_r = lin_t, lin_r
    else:
        held_t, held_r = np.matmul(weights, ht), np.matmul(weights, hr)
    out[:, _S1R] = held_r[:, 1]
    out[:, _S1T] = held_t[:, 1]
    out[:, _S0R] = held_r[:, 0]
    out[:, _S0T] = held_t[:, 0]
    if valid is None:
        out[:, _N] = m
        out[:, _BAD] = 0
    else:
        good = valid.sum(axis=1)
        out[:, _N] = good
        out[:, _BAD] = m - good
    return out
