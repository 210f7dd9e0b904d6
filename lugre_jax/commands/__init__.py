"""The `lugre-jax` commands: a module per command (or per group of commands), each with
`add(subparsers)`, which declares its arguments, and the run those name
(`set_defaults(func=...)`). `cli.py` only dispatches and maps errors to exit codes.

Nothing heavy at module level: `lugre-jax --help` imports every command module, and
answers without JAX, NumPy or pandas (tests/test_cli.py checks).
"""
