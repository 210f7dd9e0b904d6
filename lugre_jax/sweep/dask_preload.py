"""A Dask worker preload that sets a worker up to solve lugre-jax sweeps:

    dask worker tcp://SCHEDULER:8786 --nthreads 1 --preload lugre_jax.sweep.dask_preload

(what `lugre-jax worker tcp://SCHEDULER:8786` runs). Imported in the worker process before
any task, so the environment is in place before JAX and equinox are imported there: one
XLA thread per worker, and equinox's runtime checks as NaN (`runtime.worker_environment`).
"""

from __future__ import annotations

import os

from ..runtime import worker_environment

os.environ.update(worker_environment())


def dask_setup(worker) -> None:  # noqa: ARG001 - Dask's preload hook
    """Nothing more: the sweep's client registers the rest (`dask_executor._Runtime`)."""
