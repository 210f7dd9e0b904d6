"""A digest of every program the engine traces, to show that a refactor of the solver left
them as they were: each program on a fixed small layout through `jax.make_jaxpr`, its text
with the variables renamed in order of appearance (and no object addresses), hashed; and
a digest of its dataflow graph, which does not depend on the order of independent
equations (two programs with equal graphs compute the same values by the same operations).

    .venv/bin/python -m benchmarks.jaxpr_digest [--only NAME ...] [--out FILE.json]
        [--text DIR]

Programs: the slot loop plain, with sensitivities (one metric, and metrics of every kind:
tracks, history, gates), saving trajectories (with and without their sensitivities), with
Jacobian reuse and with diffrax's Kvaerno5; the gate loop as the Bayes study calls it
(values, and with the Jacobian in its inferred parameters); `simulate`'s member solve and
the chunked path's member with its Jacobian. Run it before and after a change: equal
digests are equal programs, equal graphs are the same program written in another order
(the equation counts say by how much two differ; `--text` writes the programs to diff).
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


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class _Canonical:
    """A jaxpr as text with its variables named by order of first appearance (v0, v1, ...)
    and its parameters without object addresses: equal for equal programs whatever names
    JAX gave them; its equations counted, those of inner jaxprs (loop bodies, branches,
    custom rules) included; and a digest of its dataflow graph (each value hashed from
    the equation that makes it and that equation's inputs, Merkle-style), equal for
    programs that differ only in the order of independent equations."""

    def __init__(self):
        self.names: dict[int, str] = {}
        self.nodes: dict[int, str] = {}  # a variable's hash in the dataflow graph
        self.lines: list[str] = []
        self.equations = 0

    def atom(self, atom) -> str:
        from jax.extend.core import Literal

        if isinstance(atom, Literal):
            return f"{atom.val!r}:{atom.aval.str_short()}"
        name = self.names.setdefault(id(atom), f"v{len(self.names)}")
        return f"{name}:{atom.aval.str_short()}"

    def node(self, atom) -> str:
        from jax.extend.core import Literal

        return f"{atom.val!r}:{atom.aval.str_short()}" if isinstance(atom, Literal) else (
            self.nodes[id(atom)])  # fmt: skip

    def param(self, value) -> tuple[str, str]:
        """A parameter of an equation: (its text, its part of the equation's hash)."""
        from jax.extend.core import ClosedJaxpr, Jaxpr

        consts = ()
        if isinstance(value, ClosedJaxpr):
            consts = value.consts
            self.constants(consts)
            value = value.jaxpr
        if isinstance(value, Jaxpr):
            return "{jaxpr above}", self.jaxpr(value, consts)
        if isinstance(value, tuple | list) and value and all(
                isinstance(v, ClosedJaxpr | Jaxpr) for v in value):  # fmt: skip
            parts = [self.param(v) for v in value]
            return ("(" + ", ".join(t for t, _ in parts) + ")", _sha(" ".join(g for _, g in parts)))
        text = _ADDRESS.sub("", repr(value))
        return text, text

    def constants(self, values) -> str:
        """The values a closed jaxpr holds (its text shows only their shapes)."""
        import numpy as np

        data = b"".join(np.asarray(v).tobytes() for v in values)
        self.lines.append(f"constants {len(values)} {hashlib.sha256(data).hexdigest()}")
        return self.lines[-1]

    def jaxpr(self, jaxpr, consts=()) -> str:
        """Append `jaxpr`'s text; return its graph's digest."""
        import numpy as np

        atoms = lambda xs: " ".join(self.atom(x) for x in xs)  # noqa: E731
        self.lines.append(f"{{ {atoms(jaxpr.constvars)} ; {atoms(jaxpr.invars)} .")
        for i, var in enumerate(jaxpr.constvars):
            value = np.asarray(consts[i]).tobytes().hex() if i < len(consts) else ""
            self.nodes[id(var)] = _sha(f"constant {i} {var.aval.str_short()} {value}")
        for i, var in enumerate(jaxpr.invars):
            self.nodes[id(var)] = f"input {i} {var.aval.str_short()}"
        made = []
        for eqn in jaxpr.eqns:
            self.equations += 1
            params = {k: self.param(v) for k, v in sorted(eqn.params.items())}
            self.lines.append(f"{atoms(eqn.outvars)} = {eqn.primitive.name}"
                              f"{ {k: t for k, (t, _) in params.items()} } "
                              f"{atoms(eqn.invars)}")  # fmt: skip
            made.append(_sha(f"{eqn.primitive.name} {[(k, g) for k, (_, g) in params.items()]} "
                             f"{[self.node(x) for x in eqn.invars]}"))  # fmt: skip
            for j, var in enumerate(eqn.outvars):
                self.nodes[id(var)] = _sha(f"{made[-1]} {j} {var.aval.str_short()}")
        self.lines.append(f"}} -> {atoms(jaxpr.outvars)}")
        return _sha(f"{sorted(made)} -> {[self.node(x) for x in jaxpr.outvars]}")


def digest(name: str, text_dir: Path | None = None) -> dict:
    import jax

    fn, args = PROGRAMS[name]()
    closed = jax.make_jaxpr(fn)(*args)
    text = _Canonical()
    text.constants(closed.consts)
    graph = text.jaxpr(closed.jaxpr, closed.consts)
    joined = "\n".join(text.lines)
    if text_dir is not None:  # to diff two runs' programs where their digests differ
        (text_dir / f"{name}.txt").write_text(joined)
    digest = hashlib.sha256(joined.encode()).hexdigest()
    return {"sha256": digest, "graph": graph, "equations": len(closed.jaxpr.eqns),
            "equations_nested": text.equations}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(PROGRAMS), default=list(PROGRAMS))
    parser.add_argument("--out", type=Path, help="write the digests as JSON")
    parser.add_argument("--text", type=Path, help="write each program's canonical text here")
    args = parser.parse_args(argv)
    from lugre_jax import runtime

    runtime.configure(cache=False)
    if args.text:
        args.text.mkdir(parents=True, exist_ok=True)
    digests = {}
    for name in args.only:
        digests[name] = digest(name, args.text)
        row = digests[name]
        print(f"{name:30s} {row['sha256'][:16]} {row['graph'][:16]} {row['equations']:5d} "
              f"{row['equations_nested']:6d}", flush=True)  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(digests, indent=1) + "\n")
    return digests


if __name__ == "__main__":
    main()
