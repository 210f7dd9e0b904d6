"""The Dask worker preload's former name, kept for `dask worker --preload
lugre_jax.sweep.dask_preload` as docs/sweeps.md gave it: the preload is
`lugre_jax.execution.dask_preload`, which this imports (setting the environment as it does).
"""

from ..execution.dask_preload import claim_core, dask_setup

__all__ = ["claim_core", "dask_setup"]
