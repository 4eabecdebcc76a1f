"""Run the model's small matrix products on one BLAS thread.

The products here are 48 x 48 and (16 x 48) x (48 x 5888): BLAS worker threads only add synchronisation, and on a
busy 2-core machine they made stepping 10-20x slower (measured). threadpoolctl (optional dependency) limits the
threads only inside the model's calls; without it the package sets OPENBLAS_NUM_THREADS=1 if numpy is not yet loaded.
"""

import contextlib

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - exercised only without the optional dependency
    ThreadpoolController = None

_controller = None


def single_thread():
    """Context manager limiting BLAS to one thread (a no-op without threadpoolctl)."""
    global _controller
    if ThreadpoolController is None:
        return contextlib.nullcontext()
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api="blas")
