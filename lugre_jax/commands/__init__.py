"""The `lugre-jax` commands: a module per command, each with `add(subparsers)`, which
declares its arguments (`arguments.command`: its docstring is its --help description),
and `run(args)`, what it does. `cli.py` only dispatches and maps errors to exit codes.

Nothing heavy at module level: `lugre-jax --help` imports every command module, and
answers without JAX, NumPy or pandas (tests/test_cli.py checks).
"""
