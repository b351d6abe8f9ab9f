"""Drift compensation: the offset that keeps a drifting film's reconstructed force at zero out of contact.

A film whose ADC offset drifts by ``e`` counts feeds ``e`` into the signal stage's
inverse high-pass, which integrates it into a force (``e / tau`` counts a second):
within seconds the taxel reads a contact of its own while the jaw is open. The
tracked offset of the health checks (``HealthMonitor``, the film's level against its
neighbours') cannot simply be subtracted: on clean tissue it holds release tails of
up to 290 counts, which the reconstruction inverts correctly.

What is learnt instead is the offset the reconstruction itself says is missing.
On hops where the jaw is open (at most ``drift_jaw_contacts`` taxels in contact:
those a drift holds there) and a taxel's neighbours carry no load (at most one of
them over ``drift_unloaded_n``, the rest the reference), a film's hop-mean force
against its unloaded neighbours' mean is a force no tissue makes: its excess.
Until a film's excess leaves a dead band (``drift_band_n``, 1.6 x the largest that
clean tissue showed on five phantoms) nothing is learnt, so a clean stream reads
exactly as without the compensation. From then on (until a tare re-reads the ADC
offsets) the film's offset is a PI controller of its excess on those hops: the
integral (``drift_gain`` of the excess a hop) follows the drift, the proportional
part (``drift_damping`` x the latest excess) damps the loop, which otherwise rings
with a period of about 20 s (the integrator's output reaches the force through the
amplifier's own integration). Nothing is learnt under a grasp: both parts hold,
so a held force is never baselined away. A film whose excess stays beyond the
band for ``drift_unfollowed_s`` of learning hops in a row drifts faster than this
follows (``unfollowed``): the health checks mask it as drifting.

Per hop it is a few numpy calls, and those only on open-jaw hops (one sparse
product over the neighbourhoods); on the others one count of the contacts.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse


def neighbour_matrix(rows: int, cols: int) -> sparse.csr_matrix:
    """``(taxels, taxels)``: 1 where two taxels are 8-neighbours on the face (row-major)."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    pairs = []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr or dc:
                at = (r + dr >= 0) & (r + dr < rows) & (c + dc >= 0) & (c + dc < cols)
                pairs.append((np.flatnonzero(at), ((r + dr) * cols + c + dc)[at]))
    i = np.concatenate([p[0] for p in pairs])
    j = np.concatenate([p[1] for p in pairs])
    return sparse.csr_matrix((np.ones(len(i)), (i, j)), shape=(rows * cols, rows * cols))


class DriftCompensation:
    """Each film's learnt offset (counts, ``(2, taxels)``: rigid, total), carried from hop to hop.

    ``offset`` is what the reconstruction subtracts; it moves only in ``learn``, on
    open-jaw hops, and is exactly zero until a film's force leaves the dead band.
    """

    def __init__(self, rows: int, cols: int, newtons_per_count: np.ndarray, hop_s: float, settings,
                 force_only: bool = False) -> None:
        """``newtons_per_count`` ``(2, taxels)``; ``settings`` a ``HealthSettings``. ``force_only``: off. A
        force-only pad is pressed by point loads on one taxel, which the neighbour reference would learn as a
        drift and mask (a 2 s press on a 4x3 pad was); a grasper's tissue loads its neighbours too."""
        self._adjacent = neighbour_matrix(rows, cols)
        self._degree = np.asarray(self._adjacent.sum(axis=1)).ravel()
        self._band = settings.drift_band_n / newtons_per_count  # (2, taxels) counts
        self._unloaded = settings.drift_unloaded_n / newtons_per_count[1]
        self._gain = settings.drift_gain
        self._damping = settings.drift_damping
        self._jaw_contacts = int(settings.drift_jaw_contacts)
        self._on = bool(settings.drift_compensation) and not force_only
        self._unfollowed_hops = max(1, round(settings.drift_unfollowed_s / hop_s))
        self.reset()

    def reset(self) -> None:
        self.offset = np.zeros_like(self._band)
        self._integral = np.zeros_like(self._band)
        self._proportional = np.zeros_like(self._band)
        self._established = np.zeros(self._band.shape, bool)  # a film's force once left the dead band
        # learning hops in a row with the excess beyond the band, and within it; a film beyond it for
        # drift_unfollowed_s of them drifts faster than the compensation follows (a health fault) until
        # it is within it as long
        self._beyond = np.zeros(self._band.shape, np.int64)
        self._within = np.zeros(self._band.shape, np.int64)
        self.unfollowed = np.zeros(self._band.shape, bool)
        self.active = False  # any offset nonzero

    def learn(self, force_counts: np.ndarray, contact: np.ndarray, latched: np.ndarray, contacts: int) -> bool:
        """One hop: its hop-mean forces ``(2, taxels)`` (counts, as reconstructed with ``offset``), contact and
        latched faults ``(taxels,)`` and how many taxels are in contact; whether ``offset`` changed.

        A latched taxel (a saturated or invalid sample since the last tare) reads no force: it learns
        nothing and is no one's reference."""
        if not self._on or contacts > self._jaw_contacts:
            return False
        unloaded = (np.abs(force_counts[1]) < self._unloaded) & ~contact & ~latched
        weights = np.vstack([force_counts * unloaded, unloaded]).T
        around = self._adjacent @ weights  # (taxels, 3): the unloaded neighbours' force sums and count
        n = around[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            excess = force_counts - around[:, :2].T / n
        quiet = (n >= 3) & (self._degree - n <= 1) & ~latched
        excess = np.where(quiet, excess, 0.0)
        self._established |= np.abs(excess) > self._band
        if not self._established.any():
            return False
        learn = self._established & quiet
        beyond = learn & (np.abs(excess) > self._band)
        within = learn & ~beyond
        self._beyond = np.where(beyond, self._beyond + 1, np.where(within, 0, self._beyond))
        self._within = np.where(within, self._within + 1, np.where(beyond, 0, self._within))
        self.unfollowed = (self.unfollowed | (self._beyond >= self._unfollowed_hops)) & (
            self._within < self._unfollowed_hops)
        self._integral += np.where(learn, self._gain * excess, 0.0)
        self._proportional = np.where(learn, self._damping * excess, self._proportional)
        np.add(self._integral, self._proportional, out=self.offset)
        self.active = True
        return True
