"""A digest of every program the engine traces, to show that a refactor of the solver left
them as they were: each program on a fixed small layout through `jax.make_jaxpr`, its text
with the variables renamed in order of appearance (and no object addresses), hashed.

    .venv/bin/python -m benchmarks.jaxpr_digest [--only NAME ...] [--out FILE.json]

Programs: the slot loop plain, with sensitivities (one metric, and metrics of every kind:
tracks, history, gates), saving trajectories (with and without their sensitivities), with
Jacobian reuse and with diffrax's Kvaerno5; the gate loop as the Bayes study calls it
(values, and with the Jacobian in its inferred parameters); `simulate`'s member solve and
the chunked path's member with its Jacobian. Run it before and after a change: equal
digests are equal programs (the equation counts say by how much two differ).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from pathlib import Path

GATES = ((0.05, 0.11), (0.07, 0.13), (0.12, 0.18))
# The Bayes study's call: its paper data infer these under three loads (`sweeps/bayes_paper.toml`).
INFERRED = ("C", "Fc", "Fs", "sigma2")
CONDITIONS = (70.0, 82.0, 100.0)
WRT = ("m", "C", "E")
EVERY_KIND = ("v_plateau", "v_peak", "t_settle", "t_gate0", "v_gate2")


def _settings(**changes):
    """A sweep's settings (`defaults.CONFIG`: a fused solver) with three gates."""
    from lugre_jax.defaults import CONFIG
    from lugre_jax.solver.settings import SolverSettings

    sweep = {"solver": CONFIG["solver"], "max_steps": CONFIG["max_steps"]}
    return SolverSettings(**{"t1": 2.0, "gates": GATES, **sweep, **changes})


def _slot_loop(sensitivity=None, saved=None, **changes):
    """(function, arguments) of the slot loop of a small layout (`slots_compiled.traced`)."""
    from lugre_jax.solver import slots, slots_compiled
    from lugre_jax.solver.saveat import SaveAt

    saveat = None
    if saved is not None:
        saveat = SaveAt(("v", "p2", "F"), n_times=41, per_iteration=4, sensitivities=saved)
    layout = slots.Layout(_settings(**changes).structure(), width=8, queue=16, lanes=4,
                          inner=4, sensitivity=sensitivity, saveat=saveat)  # fmt: skip
    return slots_compiled.traced(layout), slots_compiled.signature(layout)


def _gate_loop(jacobian: bool):
    """The gate loop for a batch of θ, each under `CONDITIONS` (as `bayes.predictor` and
    `benchmarks/gate_loop.py` call it)."""
    import jax
    import jax.numpy as jnp

    from lugre_jax.model.params import Params
    from lugre_jax.solver import gate_loop

    settings = _settings(t1=7.0, adjoint="forward")
    structure, numbers = settings.structure(), settings.numbers()
    columns = tuple(f"t_gate{i}" for i in range(len(GATES)))
    assert gate_loop.supports(structure, columns)

    def predict(theta):
        def condition(m):
            member = Params(m=m, **{n: theta[i] for i, n in enumerate(INFERRED)})
            out = gate_loop.gate_metrics(member, structure, numbers)
            return jnp.stack([out[c] for c in columns])

        return jax.vmap(condition)(jnp.asarray(CONDITIONS)).reshape(-1)

    def with_jacobian(theta):
        return jax.jacfwd(lambda t: (lambda y: (y, y))(predict(t)), has_aux=True)(theta)

    fn = jax.vmap(with_jacobian if jacobian else predict)
    return fn, (jax.ShapeDtypeStruct((2, len(INFERRED)), jnp.float64),)


def _member(jacobian: bool):
    """`simulate`'s member solve (`member.member_simulator`, the API's solver), or the
    chunked path's member with its Jacobian (`sensitivity.member_metrics_with_jacobian`)."""
    from lugre_jax.defaults import API
    from lugre_jax.model.params import Params, columns_example
    from lugre_jax.solver import member, sensitivity

    settings = _settings(n_save=101, solver=API["solver"], max_steps=API["max_steps"])
    structure, numbers = settings.structure(), settings.numbers()

    def fn(columns, numbers):
        if jacobian:
            return sensitivity.member_metrics_with_jacobian(
                Params(**columns), structure, numbers, EVERY_KIND, WRT)
        return member.simulate_traced(Params(**columns), structure, numbers)

    return fn, (columns_example(()), numbers.example())


PROGRAMS = {
    "slots": lambda: _slot_loop(),
    "slots_sensitivity": lambda: _slot_loop(sensitivity=(("v_plateau",), WRT)),
    "slots_sensitivity_every_kind": lambda: _slot_loop(sensitivity=(EVERY_KIND, WRT)),
    "slots_saved": lambda: _slot_loop(saved=False),
    "slots_saved_sensitivity": lambda: _slot_loop(sensitivity=(("v_plateau",), WRT),
                                                  saved=True),
    "slots_saved_plain_sensitivity": lambda: _slot_loop(sensitivity=(("v_plateau",), WRT),
                                                        saved=False),
    "slots_jacobian_reuse": lambda: _slot_loop(jacobian_reuse=8),
    "slots_kvaerno5": lambda: _slot_loop(sensitivity=(("v_peak",), WRT), solver="Kvaerno5"),
    "gate_loop": lambda: _gate_loop(jacobian=False),
    "gate_loop_jacobian": lambda: _gate_loop(jacobian=True),
    "member_simulate": lambda: _member(jacobian=False),
    "member_jacobian": lambda: _member(jacobian=True),
}

_ADDRESS = re.compile(r" at 0x[0-9a-f]+")


class _Canonical:
    """A jaxpr as text with its variables named by order of first appearance (v0, v1, ...)
    and its parameters without object addresses: equal for equal programs whatever names
    JAX gave them; and its equations counted, those of inner jaxprs (loop bodies,
    branches, custom rules) included."""

    def __init__(self):
        self.names: dict[int, str] = {}
        self.lines: list[str] = []
        self.equations = 0

    def atom(self, atom) -> str:
        from jax.extend.core import Literal

        if isinstance(atom, Literal):
            return f"{atom.val!r}:{atom.aval.str_short()}"
        name = self.names.setdefault(id(atom), f"v{len(self.names)}")
        return f"{name}:{atom.aval.str_short()}"

    def param(self, value) -> str:
        from jax.extend.core import ClosedJaxpr, Jaxpr

        if isinstance(value, ClosedJaxpr):
            self.constants(value.consts)
            value = value.jaxpr
        if isinstance(value, Jaxpr):
            self.jaxpr(value)
            return "{jaxpr above}"
        if isinstance(value, tuple | list) and value and all(
                isinstance(v, ClosedJaxpr | Jaxpr) for v in value):  # fmt: skip
            return "(" + ", ".join(self.param(v) for v in value) + ")"
        return _ADDRESS.sub("", repr(value))

    def constants(self, values) -> None:
        """The values a closed jaxpr holds (its text shows only their shapes)."""
        import numpy as np

        data = b"".join(np.asarray(v).tobytes() for v in values)
        self.lines.append(f"constants {len(values)} {hashlib.sha256(data).hexdigest()}")

    def jaxpr(self, jaxpr) -> None:
        atoms = lambda xs: " ".join(self.atom(x) for x in xs)  # noqa: E731
        self.lines.append(f"{{ {atoms(jaxpr.constvars)} ; {atoms(jaxpr.invars)} .")
        for eqn in jaxpr.eqns:
            self.equations += 1
            params = {k: self.param(v) for k, v in sorted(eqn.params.items())}
            self.lines.append(f"{atoms(eqn.outvars)} = {eqn.primitive.name}{params} "
                              f"{atoms(eqn.invars)}")  # fmt: skip
        self.lines.append(f"}} -> {atoms(jaxpr.outvars)}")


def digest(name: str) -> dict:
    import jax

    fn, args = PROGRAMS[name]()
    closed = jax.make_jaxpr(fn)(*args)
    text = _Canonical()
    text.constants(closed.consts)
    text.jaxpr(closed.jaxpr)
    digest = hashlib.sha256("\n".join(text.lines).encode()).hexdigest()
    return {"sha256": digest, "equations": len(closed.jaxpr.eqns),
            "equations_nested": text.equations}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(PROGRAMS), default=list(PROGRAMS))
    parser.add_argument("--out", type=Path, help="write the digests as JSON")
    args = parser.parse_args(argv)
    from lugre_jax import runtime

    runtime.configure(cache=False)
    digests = {}
    for name in args.only:
        digests[name] = digest(name)
        row = digests[name]
        print(f"{name:32s} {row['sha256'][:16]}  {row['equations']:5d} "
              f"{row['equations_nested']:7d}", flush=True)  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(digests, indent=1) + "\n")
    return digests


if __name__ == "__main__":
    main()
