"""The Python API's front door, for notebooks and scripts: `lugre_jax.run_sweep`,
`lugre_jax.design` and `lugre_jax.close` (re-exported by the package; docs/sweeps.md,
"From Python / notebooks"). A config is a path, a dict of its tables or a loaded one
(`inputs.py`); a sweep's result is the `Sweep` of `sweeps.py`, a design's the `Design` of
`designs.py`."""
