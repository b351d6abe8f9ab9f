"""Per-taxel columns of float32 values of any length, in bounded memory, and their exact medians.

``LogAnalysis`` reports each taxel's median over every window of a log. A median needs every
value, so keeping every map's array cost about 220 MB per hour of 16x8 data per study worker.
``Columns`` keeps the rows (one value per taxel, e.g. one map) in a block of ``block_rows`` in
memory; each full block goes to an anonymous temporary file, taxel-major, so a taxel's column is
one read per block. ``nanmedian()`` reads one column at a time: the peak is a block plus one
column (5.8 MB for a 10-hour log at the 25 ms hop), whatever the log's length. A short log (one
block) never touches the disk. The medians are ``np.nanmedian`` of exactly the values given.
"""

from __future__ import annotations

import tempfile
import warnings

import numpy as np

BLOCK_ROWS = 4096  # 4096 maps of 16x8 float32: 2 MB per block


class Columns:
    """Rows of ``shape`` (e.g. (rows, cols) taxels) appended one at a time, read back by column."""

    def __init__(self, shape: tuple[int, ...], block_rows: int = BLOCK_ROWS, dtype=np.float32) -> None:
        self.shape = tuple(shape)
        self.width = int(np.prod(self.shape))
        self.block_rows = int(block_rows)
        self.dtype = np.dtype(dtype)
        self._block = np.empty((self.block_rows, self.width), self.dtype)
        self._filled = 0
        self._blocks = 0  # full blocks written to the file
        self._file = None
        self.rows = 0

    def append(self, row) -> None:
        self._block[self._filled] = np.asarray(row, dtype=self.dtype).reshape(-1)
        self._filled += 1
        self.rows += 1
        if self._filled == self.block_rows:
            self._spill()

    def _spill(self) -> None:
        if self._file is None:
            self._file = tempfile.TemporaryFile(prefix="palpate-columns-")  # gone when closed
        self._file.seek(self._blocks * self._block.nbytes)
        self._file.write(np.ascontiguousarray(self._block.T).tobytes())  # taxel-major
        self._blocks += 1
        self._filled = 0

    def column(self, j: int) -> np.ndarray:
        """Every value of column ``j`` (flat index into ``shape``), in the order appended."""
        out = np.empty(self.rows, self.dtype)
        seg = self.block_rows * self.dtype.itemsize
        for b in range(self._blocks):
            self._file.seek(b * self._block.nbytes + j * seg)
            out[b * self.block_rows:(b + 1) * self.block_rows] = np.frombuffer(self._file.read(seg), self.dtype)
        out[self._blocks * self.block_rows:] = self._block[:self._filled, j]
        return out

    def nanmedian(self) -> np.ndarray:
        """Each column's median over its non-NaN values (NaN where it has none), ``shape``."""
        out = np.full(self.width, np.nan, self.dtype)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column: NaN
            for j in range(self.width):
                out[j] = np.nanmedian(self.column(j))
        return out.reshape(self.shape)

    def count_not_nan(self) -> np.ndarray:
        out = np.zeros(self.width, np.int64)
        for j in range(self.width):
            out[j] = np.count_nonzero(~np.isnan(self.column(j)))
        return out.reshape(self.shape)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __del__(self) -> None:
        self.close()
