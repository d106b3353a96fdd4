"""BLAS threading: some numerical loops run faster on one OpenBLAS thread."""
from __future__ import annotations

import ctypes


def _openblas_handles() -> list:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process."""
    handles = []
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({line.split()[-1] for line in fh if "openblas" in line.lower() and ".so" in line})
    except OSError:
        return handles
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                                   ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                                   ("openblas_get_num_threads", "openblas_set_num_threads")):
            if hasattr(lib, get_name) and hasattr(lib, set_name):
                handles.append((getattr(lib, get_name), getattr(lib, set_name)))
                break
    return handles


class single_thread_blas:
    """Context manager: OpenBLAS on one thread.  The fit's many tiny SVDs run ~50× slower
    with 2 threads on a busy 2-core machine (thread hand-off dominates)."""

    _handles: list | None = None

    def __enter__(self):
        if single_thread_blas._handles is None:
            single_thread_blas._handles = _openblas_handles()
        self._saved = []
        for get, set_ in self._handles:
            self._saved.append((set_, int(get())))
            set_(1)
        return self

    def __exit__(self, *exc):
        for set_, n in self._saved:
            set_(n)
