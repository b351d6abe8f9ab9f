"""The pipeline's matrix products on one BLAS thread (OpenBLAS's own threads cost more than they save).

Its products are small (a vessel test at 64 x 64: 48 x 80 by 80 x 4096, about
30 MFLOP; the pressure contrast's normal equations smaller still). On the
shared 2-core machine (load 6-10) OpenBLAS's second thread waited to be
scheduled: the vessel test took 126 ms per second of data at 64 x 64 with two
BLAS threads and 19 with one, the contrast 254 and 85 (docs/pipeline.md,
"Limits"). The live window runs beside the emulator and Xvfb, which is the
same case. Thread counts split BLAS's output, not its sums: the answers are the
same bit for bit (the frozen references hold either way).
"""

from __future__ import annotations

from threadpoolctl import ThreadpoolController


class OneBlasThread:
    """``with OneBlasThread():`` BLAS on one thread inside, the thread counts found on entry restored on exit.

    The BLAS libraries are those loaded when it is made (numpy's, and scipy's
    once imported). Setting and restoring costs about 12 us a call. The count is
    process-wide: a product on another thread meanwhile also runs on one thread.
    """

    def __init__(self) -> None:
        self._libs = [lib for lib in ThreadpoolController().lib_controllers if lib.user_api == "blas"]
        self._before: list[int] = []

    def __enter__(self) -> OneBlasThread:
        self._before = [lib.get_num_threads() for lib in self._libs]
        for lib, n in zip(self._libs, self._before, strict=True):
            if n != 1:
                lib.set_num_threads(1)
        return self

    def __exit__(self, *exc) -> None:
        for lib, n in zip(self._libs, self._before, strict=True):
            if n != 1:
                lib.set_num_threads(n)
