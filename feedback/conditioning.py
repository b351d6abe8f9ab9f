"""The charge amplifier as a discrete first-order high-pass, forward and inverse.

A PVDF film makes charge proportional to force; the charge amplifier turns it
into a voltage that forgets a constant force with time constant ``tau``:
``dv/dt = S dF/dt - v/tau``. Sampled at ``dt`` with the usual RC recursion

    v[n] = a * (v[n-1] + S*(F[n] - F[n-1])),   a = tau / (tau + dt)

whose exact inverse is ``F[n] = F[n-1] + (v[n] - v[n-1])/S + (dt/tau) * v[n]/S``.
The inverse integrates, so offset and noise random-walk; ``InverseHighPass``
adds a leak (time constant ``leak_s``) and a reset for drift control.

Both run as ``scipy.signal.lfilter`` along axis 0 with carried state, so a stream
cut into blocks of any size gives the same samples as one long block.
``HighPass`` also takes one time constant per channel (a real array's films
differ by a few percent): the recursion is then solved in closed form,
v[n] = a^(n+1) (v[-1] + sum_k a^-k dx[k]), in chunks short enough that a^-k
stays below e^20. The
simulator runs ``HighPass``'s recursion (``sim/forward.py``, tested against it);
the pipeline inverts the high-pass in closed form once per hop, which the tests
check against ``InverseHighPass`` run frame by frame.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from devices.errors import InvalidValueError
from feedback.device_config import DeviceConfig


def _check(tau_s: float, sample_rate_hz: float) -> float:
    if not (math.isfinite(tau_s) and tau_s > 0):
        raise InvalidValueError(f"tau_s must be positive and finite, got {tau_s!r}")
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise InvalidValueError(f"sample_rate_hz must be positive, got {sample_rate_hz!r}")
    return 1.0 / sample_rate_hz


POWERS_FRAMES = 64  # the forward high-pass's chunk: its power tables are 64 frames of the array
RECURSE_FRAMES = 8  # up to this many frames, the plain recursion (two array operations a frame)


class HighPass:
    """Forward charge-amplifier model: input force-like samples, output the high-passed samples.

    State per channel of ``shape`` (any trailing shape, e.g. ``(rows, cols, 2)``);
    the input before the first sample is taken as zero (amplifier settled).
    ``tau_s`` is one time constant, or an array broadcastable to ``shape``.
    """

    def __init__(self, tau_s, sample_rate_hz: float, shape: tuple[int, ...]) -> None:
        tau = np.broadcast_to(np.asarray(tau_s, dtype=np.float64), shape)
        if not (np.isfinite(tau).all() and (tau > 0).all()):
            raise InvalidValueError(f"tau_s must be positive and finite, got {tau_s!r}")
        dt = _check(float(tau.flat[0]) if tau.size else 1.0, sample_rate_hz)
        a = tau / (tau + dt)
        self.shape = tuple(shape)
        self.coefficient = a.copy()  # a = tau / (tau + dt) per channel: one frame's decay
        self._scalar = bool(a.size == 0 or np.all(a == a.flat[0]))
        if self._scalar:
            a0 = float(a.flat[0]) if a.size else 0.0
            self._b = np.array([a0, -a0])
            self._a = np.array([1.0, -a0])
            self._zi = np.zeros((1, *shape))
        else:
            self._coef = a.copy()
            # closed-form chunks: y[k] = a^(k+1) (y_prev + sum_j<=k a^-j dx[j]); a chunk short enough
            # that a^-k stays well inside float64, and its powers computed once, not per call
            self._chunk = min(max(1, int(20.0 / -math.log(float(a.min())))), POWERS_FRAMES)
            k = np.arange(self._chunk, dtype=np.float64).reshape(-1, *([1] * a.ndim))
            self._a_neg = a ** -k
            self._a_pos = a ** (k + 1)
            self._x_prev = np.zeros(shape)
            self._y_prev = np.zeros(shape)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self._scalar:
            y, self._zi = lfilter(self._b, self._a, x, axis=0, zi=self._zi)
            return y
        n = x.shape[0]
        if n == 0:
            return x.copy()
        dx = np.diff(x, axis=0, prepend=self._x_prev[None])
        y = np.empty_like(x)
        a = self._coef
        if n <= RECURSE_FRAMES:  # a few frames (the emulator's blocks): the recursion itself
            prev = self._y_prev
            for i in range(n):
                np.add(prev, dx[i], out=y[i])
                y[i] *= a
                prev = y[i]
        else:
            for start in range(0, n, self._chunk):
                m = min(self._chunk, n - start)
                acc = dx[start:start + m] * self._a_neg[:m]
                acc[0] += self._y_prev
                for i in range(1, m):  # a running sum row by row: np.cumsum along axis 0 is 10-30x slower
                    np.add(acc[i], acc[i - 1], out=acc[i])
                np.multiply(acc, self._a_pos[:m], out=y[start:start + m])
                self._y_prev = y[start + m - 1]
        self._y_prev = y[-1].copy()
        self._x_prev = x[-1].copy()
        return y

    def set_state(self, x_prev, y_prev) -> None:
        """Continue as if the last input had been ``x_prev`` and the last output ``y_prev``."""
        x_prev = np.broadcast_to(np.asarray(x_prev, dtype=np.float64), self.shape)
        y_prev = np.broadcast_to(np.asarray(y_prev, dtype=np.float64), self.shape)
        if self._scalar:  # lfilter's transposed form keeps z = a (y_prev - x_prev)
            self._zi = (self._b[0] * (y_prev - x_prev))[None].copy()
        else:
            self._x_prev, self._y_prev = x_prev.copy(), y_prev.copy()


def periodic_high_pass(make_filter, period_input, frames: int, chunk: int = 256):
    """The steady-state output of a fresh ``make_filter()`` for an input of period ``frames`` repeated for ever.

    ``period_input(start, stop)`` gives input frames ``start:stop`` of one period;
    yields the outputs of frames ``0:chunk``, ``chunk:2 chunk``, ... of that period
    (what the filter gives after the input has repeated long enough to forget its
    start). Exact for the recursion, which is linear in its state: one pass from
    ``y = 0`` (the input before frame 0 being frame ``frames - 1``) ends at ``e``,
    a pass from ``y`` ends at ``e + a^frames y``, so the periodic state is
    ``e / (1 - a^frames)``, and a second pass from it is the periodic output.
    """
    last = np.asarray(period_input(frames - 1, frames), dtype=np.float64)[0]
    first = make_filter()
    first.set_state(last, 0.0)
    end = None
    for start in range(0, frames, chunk):
        end = first(period_input(start, min(frames, start + chunk)))[-1]
    steady = make_filter()
    steady.set_state(last, end / (1.0 - steady.coefficient ** frames))
    for start in range(0, frames, chunk):
        yield steady(period_input(start, min(frames, start + chunk)))


class InverseHighPass:
    """Undo the charge amplifier: high-passed samples in, quasi-static samples out.

    ``leak_s`` is the time constant with which the reconstruction relaxes to
    zero (``inf`` for none): it bounds the random walk of noise and of residual
    offset, at the price of a held force decaying by ``t/leak_s``.
    """

    def __init__(
        self, tau_s: float, sample_rate_hz: float, shape: tuple[int, ...], leak_s: float = math.inf
    ) -> None:
        dt = _check(tau_s, sample_rate_hz)
        if not (leak_s > 0):
            raise InvalidValueError(f"leak_s must be positive (or inf), got {leak_s!r}")
        rho = math.exp(-dt / leak_s) if math.isfinite(leak_s) else 1.0
        self._b = np.array([1.0 + dt / tau_s, -1.0])
        self._a = np.array([1.0, -rho])
        self._rho = rho
        self._shape = shape
        self._zi = np.zeros((1, *shape))

    def __call__(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        x, self._zi = lfilter(self._b, self._a, v, axis=0, zi=self._zi)
        return x

    def set_state(self, last_input: np.ndarray, last_output: np.ndarray) -> None:
        """Put the filter where it was after a sample with this input and output (rewind)."""
        self._zi[0] = -np.asarray(last_input, dtype=np.float64) + self._rho * np.asarray(
            last_output, dtype=np.float64
        )

    def reset(self, mask: np.ndarray | None = None, last_input: np.ndarray | float = 0.0) -> None:
        """Zero the output (where ``mask``, else everywhere) so that only later changes count.

        ``last_input`` is the input sample just before the reset: the next sample
        is differenced against it, so a settled non-zero amplifier output is not
        read as a step of force.
        """
        state = -np.broadcast_to(np.asarray(last_input, dtype=np.float64), self._shape)
        if mask is None:
            self._zi[0] = state
        else:
            m = np.broadcast_to(mask, self._shape)
            self._zi[0][m] = state[m]


class FilmForward:
    """Forces through both films and the amplifier to int16 ADC counts: what the pipeline inverts.

    ``forces_n`` is ``(n, rows, cols, 2)``: channel 0 the force on the rigid
    cylinder, channel 1 the total force on the taxel, in N. Stateful (the
    high-pass carries over between calls); noise and ADC offset in counts are
    added before rounding, then counts are clipped to int16 as an ADC would.
    """

    def __init__(self, device: DeviceConfig) -> None:
        self.device = device
        self._hp = HighPass(device.tau_per_film_s, device.sample_rate_hz, device.info.shape)
        sens_v_per_n = np.stack([device.rigid_mv_per_n, device.total_mv_per_n], axis=-1) * 1e-3
        self._counts_per_n = sens_v_per_n / np.asarray(device.info.volts_per_count)

    def volts(self, forces_n: np.ndarray) -> np.ndarray:
        """Amplifier output voltages ``(n, rows, cols, 2)``."""
        f = np.asarray(forces_n, dtype=np.float64)
        if f.ndim != 4 or f.shape[1:] != self.device.info.shape:
            raise InvalidValueError(
                f"forces of shape {f.shape} do not match the device (n, {self.device.rows}, "
                f"{self.device.cols}, 2)")
        return self._hp(f) * (self._counts_per_n * np.asarray(self.device.info.volts_per_count))

    def counts(self, forces_n: np.ndarray, noise_counts: np.ndarray | float = 0.0,
               offset_counts: np.ndarray | float = 0.0) -> np.ndarray:
        """ADC counts, int16 ``(n, rows, cols, 2)``, saturating at -32768 and 32767."""
        f = np.asarray(forces_n, dtype=np.float64)
        if f.ndim != 4 or f.shape[1:] != self.device.info.shape:
            raise InvalidValueError(
                f"forces of shape {f.shape} do not match the device (n, {self.device.rows}, "
                f"{self.device.cols}, 2)")
        c = self._hp(f) * self._counts_per_n + noise_counts + offset_counts
        return np.clip(np.round(c), -32768, 32767).astype(np.int16)
