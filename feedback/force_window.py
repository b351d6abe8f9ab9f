"""The pipeline's signal stage: frames in, closed hops out (steps 1-4 of ``feedback.pipeline``).

Frames wait until their hop is complete; each hop is reduced to exact integer
sums; the window regression of rigid against total film force, its quality
gate, the quasi-static force (the amplifier's high-pass inverted in closed form
per hop, with drift control), contact and tare run on those sums. The map stage
(``Pipeline``) turns the closed hops into ``TactileMap``s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.errors import InvalidValueError
from feedback.adaptive_window import AdaptiveWindow
from feedback.device_config import DeviceConfig
from feedback.pipeline_settings import PipelineSettings

# Slots of the per-hop integer sums, in counts (x = total film, y = rigid film):
# the first _K go into the window ring (regression), the last _Q feed the
# quasi-static reconstruction (held counts h and their within-hop moments).
_N, _SX, _SY, _SXX, _SXY, _SYY, _BAD = range(7)
_K = 7
_S1R, _S1T, _S0R, _S0T = range(_K, _K + 4)
_Q = 4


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


class ForceWindow:
    """Per-hop sums, window regression, quasi-static force, contact and tare of one device's stream.

    Takes frames as float64 counts ``(n, 2, taxels)`` (channel 0 rigid, 1 total)
    with their times and a validity mask; not thread-safe.
    """

    def __init__(self, device: DeviceConfig, settings: PipelineSettings) -> None:
        self.device = device
        self.settings = settings
        self._hop, self._hops = self.settings.frames(device.sample_rate_hz)
        if self._hop * self._hops < 10:
            raise InvalidValueError(
                f"pipeline setting window_s = {self.settings.window_s:g} s holds fewer than 10 "
                f"frames at {device.sample_rate_hz:g} Hz; a slope needs more")
        npc = device.newtons_per_count  # (rows, cols, 2)
        self._npc_r = npc[..., 0]
        self._npc_t = npc[..., 1]
        self._full_scale_total_n = device.full_scale_n[..., 1]
        # dt / tau of each film's amplifier, (2, taxels): the file's, or an equilibration's own
        self._a = np.moveaxis(1.0 / (device.tau_per_film_s * device.sample_rate_hz), -1, 0).reshape(2, -1)
        self._rho_hop = math.exp(-self._hop / (self.settings.leak_s * device.sample_rate_hz))
        self._hop_positions = np.arange(self._hop, dtype=np.float64)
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
        self._contact = np.zeros(shape, dtype=bool)
        self._jaw_force = 0.0  # the jaw's running force (N), and its total films' last held sum
        self._jaw_last = 0.0
        self._quiet_hops = 0
        self._hops_since_tare = 0
        self._tare_pending = False

    def tare(self) -> None:
        """Zero every taxel at the next hop boundary."""
        self._tare_pending = True

    def restart(self) -> None:
        """Start the window afresh (after a loss of the source); the reconstruction carries on."""
        self._windows.reset()
        self._pending = []

    def push(self, counts: np.ndarray, times_s: np.ndarray, valid: np.ndarray | None,
             gaps_mm: np.ndarray | None = None) -> ClosedHops | None:
        """Feed consecutive frames (and their jaw gaps, if any); returns the hops they complete (None if none)."""
        if gaps_mm is None:
            gaps_mm = np.full(counts.shape[0], np.nan)
        # Frames wait until their hop is complete, so every hop is summed in one piece.
        if self._pending:
            pc, pt, pv, pg = zip(*self._pending, strict=True)
            if valid is not None or any(v is not None for v in pv):
                ones = [np.ones((c.shape[0], c.shape[2]), dtype=bool) if v is None else v
                        for c, v in zip((*pc, counts), (*pv, valid), strict=True)]
                valid = np.concatenate(ones)
            counts = np.concatenate((*pc, counts))
            times_s = np.concatenate((*pt, times_s))
            gaps_mm = np.concatenate((*pg, gaps_mm))
            self._pending = []
        n = counts.shape[0]
        hop = self._hop
        k = n // hop  # hops completed now
        m = k * hop
        if m < n:
            # a copy: the caller may reuse its buffer for the next block
            self._pending.append((counts[m:].copy(), times_s[m:], None if valid is None else valid[m:], gaps_mm[m:]))
        if k == 0:
            return None
        counts, times_s = counts[:m], times_s[:m]
        taxels = counts.shape[2]
        rigid = counts[:, 0]
        total = counts[:, 1]
        if valid is not None:
            valid = valid[:m]
            if valid.all():
                valid = None
        if valid is None:
            held_r, held_t = rigid, total
            vr, vt = rigid, total
        else:
            # Invalid samples: left out of the regression; the integrator holds the last valid one.
            idx = np.where(valid, np.arange(m)[:, None], -1)
            np.maximum.accumulate(idx, axis=0, out=idx)
            have = idx >= 0
            safe = np.maximum(idx, 0)
            held_r = np.where(have, np.take_along_axis(rigid, safe, 0), self._last_held[0])
            held_t = np.where(have, np.take_along_axis(total, safe, 0), self._last_held[1])
            vr = np.where(valid, rigid, 0.0)
            vt = np.where(valid, total, 0.0)
        shape3 = (k, hop, taxels)
        hop_sums = _hop_sums(vt.reshape(shape3), vr.reshape(shape3), held_t.reshape(shape3),
                             held_r.reshape(shape3), None if valid is None else valid.reshape(shape3),
                             self._hop_positions)
        ends = np.arange(hop, m + 1, hop)
        last = np.stack([held_r[ends - 1], held_t[ends - 1]], axis=1)  # (k, 2, taxels)
        self._last_held = last[-1]
        # the jaw's total films, weighted to newtons (and by dt/tau): what its force is rebuilt from
        jaw_counts = (held_t @ np.stack([self._npc_t.ravel(), self._npc_t.ravel() * self._a[1]], axis=1))
        return self._close_hops(hop_sums, times_s[ends - 1], last, jaw_counts.reshape(k, hop, 2),
                                np.asarray(gaps_mm[:m], dtype=float).reshape(k, hop))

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
        full = full.reshape(k, *shape)
        nv = w[:, _N]
        with np.errstate(invalid="ignore", divide="ignore"):
            sx, sy = w[:, _SX], w[:, _SY]
            sxx = w[:, _SXX] - sx * sx / nv
            sxy = w[:, _SXY] - sx * sy / nv
            syy = w[:, _SYY] - sy * sy / nv
            slope_counts = sxy / sxx
            resid = np.maximum(syy - slope_counts * sxy, 0.0)
            se_counts = np.sqrt(resid / (nv - 2) / sxx)
            r2 = sxy * sxy / (sxx * syy)
            amplitude = np.sqrt(np.maximum(sxx, 0.0) / nv) * self._npc_t
            window_bad = w[:, _BAD] > 0
            quality = ((nv > 2) & (sxx > 0) & np.isfinite(slope_counts) & ~window_bad
                       & (amplitude >= st.min_amplitude_n) & (r2 >= st.min_r2) & full)
            quiet = (np.where(window_bad, True, amplitude < st.quiet_amplitude_n) & full).all(axis=(1, 2))
        scale = self._npc_r / self._npc_t  # counts slope -> newton slope

        npc = np.stack([self._npc_r.ravel(), self._npc_t.ravel()])
        taxels = npc.shape[1]
        forces = np.empty((k, 2, taxels))
        contact = np.empty((k, taxels), dtype=bool)
        latched = np.empty((k, taxels), dtype=bool)
        bad = hop_sums[:, _BAD] > 0
        was_contact = self._contact.ravel()
        npc_t = self._npc_t.ravel()
        jaw_offset = np.empty(k)  # per hop: the offsets' share of the (dt/tau) term
        terms, first = None, 0
        for j in range(k):
            if terms is None:  # (again after a tare that moved the offsets)
                terms, first = self._reconstruction_terms(hop_sums[j:], last_held[j:]), j
            before, mean_a, mean_b, end_a, end_b = (t[j - first] for t in terms)
            jaw_offset[j] = (npc_t * self._a[1]) @ self._offset[1]
            self._latched |= bad[j]
            # Quasi-static force over the hop (counts), the inverse high-pass in closed form.
            base = self._q - before
            mean_q = base + mean_a + mean_b
            end_q = base + end_a + end_b
            self._hop_end_held = last_held[j]
            f = mean_q * npc
            total = f[1]
            c = ((total >= st.contact_on_n) | (was_contact & (total >= st.contact_off_n))) & ~self._latched
            was_contact = c
            forces[j], contact[j], latched[j] = f, c, self._latched
            # Drift control: taxels out of contact relax to zero; a held force does not.
            self._q = np.where(c, end_q, self._rho_hop * end_q)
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
        steps = np.diff(jaw_counts[..., 0].ravel(), prepend=self._jaw_last) \
            + (jaw_counts[..., 1] - jaw_offset[:, None]).ravel()
        jaw_force = (self._jaw_force + np.cumsum(steps)).reshape(k, -1)
        self._jaw_last, self._jaw_force = float(jaw_counts[-1, -1, 0]), float(jaw_force[-1, -1])
        return ClosedHops(times_s, forces, grasp, contact, latched, invalid,
                          slope_counts * scale, se_counts * scale, r2, amplitude, gate, jaw_force, gaps_mm, full)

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



def _hop_sums(vt, vr, ht, hr, valid, pos) -> np.ndarray:
    """Per-hop sums ``(h, _K + _Q, taxels)`` of frames ``(h, m, taxels)``; ``pos`` = (m,) positions.

    Counts are integers held in float64, and every sum stays far below 2**53,
    so the sums are exact: the same whatever order (or chopping) they are taken in.
    The plain and position-weighted sums are one matrix product per film (BLAS).
    """
    h, m, t = vt.shape
    out = np.empty((h, _K + _Q, t))
    weights = np.stack([np.ones(m), pos])  # (2, m): sum, and sum weighted by the frame's position
    lin_t, lin_r = np.matmul(weights, vt), np.matmul(weights, vr)  # (h, 2, t)
    out[:, _SX] = lin_t[:, 0]
    out[:, _SY] = lin_r[:, 0]
    out[:, _SXX] = np.einsum("hft,hft->ht", vt, vt)
    out[:, _SXY] = np.einsum("hft,hft->ht", vt, vr)
    out[:, _SYY] = np.einsum("hft,hft->ht", vr, vr)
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
