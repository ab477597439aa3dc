"""BLAS on one thread for the length of a call: the solvers' linear algebra is many
small matrices (batched SVDs of 6×6 to 9×7, products of a few hundred entries), which
OpenBLAS's threads only slow down. Measured: a batch of 256 anchor solves took 1.04 ms
per instance of CPU with OpenBLAS threads and 0.59 ms on one; certification 4× the CPU
time on two busy cores; the estimation's refinement 15× slower."""

from contextlib import contextmanager

_CONTROLLER = []


@contextmanager
def one_blas_thread():
    """Limit BLAS to one thread inside the block (~12 µs to enter and leave; finding
    the libraries takes milliseconds, once per process)."""
    if not _CONTROLLER:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER.append(ThreadpoolController())
    with _CONTROLLER[0].limit(limits=1, user_api="blas"):
        yield
