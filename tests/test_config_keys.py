"""No config key is silently ignored: every documented key of a sweep or a design study
either changes what is run (the workers' solve, the members, what is reported) or is
refused with one line naming it."""

import copy
import dataclasses

import pytest

from lugre_jax.studies.design import _DESIGN_KEYS, load_design
from lugre_jax.sweep import ConfigError, members
from lugre_jax.sweep import config as config_mod
from lugre_jax.sweep.config import parse_config
from lugre_jax.sweep.engine import session_spec
from lugre_jax.sweep.trajectories import OUTPUT_KEYS

BASE = {
    "sweep": {"method": "sobol", "n": 8, "seed": 0},
    "params": {"m": {"low": 60.0, "high": 100.0}},
}


def effect(raw: dict):
    """What a config makes happen: the workers' solve, the members, where and in which
    order they run, and what is reported; or the ConfigError's key."""
    try:
        config = parse_config(copy.deepcopy(raw))
        table = members(config)
    except ConfigError as exc:
        return ("refused", exc.key)
    return (session_spec(config), config.execution.workers, config.execution.order,
            config.execution.retry_max_steps, config.spec, config.sensitivity, config.output,
            table.to_numpy().tobytes(), tuple(table.columns))  # fmt: skip


def edited(path: tuple[str, ...], value, base=BASE) -> dict:
    raw = copy.deepcopy(base)
    target = raw
    for key in path[:-1]:
        target = target.setdefault(key, {})
    target[path[-1]] = value
    return raw


WITH_NORMAL = edited(("params", "m"), {"dist": "normal", "mean": 80.0, "sd": 5.0})
WITH_TRIANGLE = edited(("params", "m"), {"dist": "triangular", "low": 60.0, "mode": 70.0,
                                         "high": 100.0})  # fmt: skip
WITH_LOGNORMAL = edited(("params", "m"), {"dist": "lognormal", "median": 80.0, "sigma": 0.1})
WITH_TWO = edited(("params", "C"), {"low": 3e-7, "high": 4e-7})

# (table, key) → (base config, edited config); every key of every table below is listed.
EDITS = {
    ("sweep", "method"): (BASE, edited(("sweep", "method"), "lhs")),
    ("sweep", "n"): (BASE, edited(("sweep", "n"), 9)),
    ("sweep", "seed"): (BASE, edited(("sweep", "seed"), 1)),
    ("sweep", "file"): (BASE, edited(("sweep", "file"), "points.csv")),
    ("params", "dist"): (BASE, edited(("params", "m", "dist"), "triangular")),
    ("params", "low"): (BASE, edited(("params", "m", "low"), 50.0)),
    ("params", "high"): (BASE, edited(("params", "m", "high"), 90.0)),
    ("params", "scale"): (BASE, edited(("params", "m", "scale"), "log")),
    ("params", "values"): (BASE, edited(("params", "m", "values"), [1.0])),
    ("params", "count"): (BASE, edited(("params", "m", "count"), 3)),
    ("params", "mean"): (WITH_NORMAL, edited(("params", "m", "mean"), 81.0, WITH_NORMAL)),
    ("params", "sd"): (WITH_NORMAL, edited(("params", "m", "sd"), 6.0, WITH_NORMAL)),
    ("params", "median"): (WITH_LOGNORMAL, edited(("params", "m", "median"), 81.0,
                                                  WITH_LOGNORMAL)),
    ("params", "sigma"): (WITH_LOGNORMAL, edited(("params", "m", "sigma"), 0.2, WITH_LOGNORMAL)),
    ("params", "mode"): (WITH_TRIANGLE, edited(("params", "m", "mode"), 80.0, WITH_TRIANGLE)),
    ("base", "*"): (BASE, edited(("base", "Fs"), 190.0)),
    ("correlation", "pairs"): (WITH_TWO, edited(("correlation", "pairs"), [["m", "C", 0.5]],
                                                WITH_TWO)),
    ("spec", "low"): (BASE, edited(("spec", "v_plateau"), {"low": 0.05})),
    ("spec", "high"): (BASE, edited(("spec", "v_plateau"), {"high": 0.05})),
    ("execution", "batching"): (BASE, edited(("execution", "batching"), "chunks")),
    ("execution", "width"): (BASE, edited(("execution", "width"), 64)),
    ("execution", "segment"): (BASE, edited(("execution", "segment"), 64)),
    ("execution", "chunk_size"): (BASE, edited(("execution", "chunk_size"), 64)),
    ("execution", "workers"): (BASE, edited(("execution", "workers"), 1)),
    ("execution", "order"): (BASE, edited(("execution", "order"), "none")),
    ("execution", "retry_max_steps"): (BASE, edited(("execution", "retry_max_steps"), 9000)),
    ("sensitivity", "metrics"): (edited(("sensitivity", "metrics"), ["v_plateau"]),
                                 edited(("sensitivity", "metrics"), ["v_peak"])),
    ("sensitivity", "wrt"): (edited(("sensitivity", "metrics"), ["v_plateau"]),
                             edited(("sensitivity", "wrt"), ["C"])),
    ("sensitivity", "global"): (edited(("sensitivity", "metrics"), ["v_plateau"]),
                                edited(("sensitivity", "global"), "sobol")),
}
WITH_OUTPUT = edited(("output", "times"), [0.1, 0.2])
WITH_BOTH = edited(("sensitivity", "metrics"), ["v_plateau"], WITH_OUTPUT)
EDITS.update({
    ("output", "times"): (WITH_OUTPUT, edited(("output", "times"), [0.1, 0.3], WITH_OUTPUT)),
    ("output", "trajectories"): (WITH_OUTPUT, edited(("output", "trajectories"), 2,
                                                     WITH_OUTPUT)),
    ("output", "variables"): (WITH_OUTPUT, edited(("output", "variables"), ["v"], WITH_OUTPUT)),
    ("output", "sensitivities"): (WITH_BOTH, edited(("output", "sensitivities"), True,
                                                    WITH_BOTH)),
    ("output", "seed"): (edited(("output", "trajectories"), 2, WITH_OUTPUT),
                         edited(("output", "seed"), 1,
                                edited(("output", "trajectories"), 2, WITH_OUTPUT))),
})
SIMULATION = {"t1": 1.0, "rtol": 1e-7, "atol": 1e-7, "solver": "FusedKvaerno5",
              "max_steps": 4000, "gates": [[0.06, 0.12]], "n_save": 11, "dt_max": 0.01,
              "stop_fraction": 0.9, "friction": "dahl"}  # fmt: skip
for key, value in SIMULATION.items():
    EDITS[("simulation", key)] = (BASE, edited(("simulation", key), value))


def test_every_documented_sweep_key_is_walked():
    documented = {
        "sweep": config_mod._SWEEP_KEYS, "params": config_mod._PARAM_KEYS,
        "simulation": config_mod._SIMULATION_KEYS, "execution": config_mod._EXECUTION_KEYS,
        "sensitivity": config_mod._SENSITIVITY_KEYS, "correlation": ("pairs",),
        "spec": ("low", "high"), "base": ("*",), "output": OUTPUT_KEYS,
    }  # fmt: skip
    walked = {(table, key) for table, key in EDITS}
    assert walked == {(t, k) for t, keys in documented.items() for k in keys}
    assert set(documented) == set(config_mod._TABLES)


@pytest.mark.parametrize("where", list(EDITS), ids=lambda w: ".".join(w))
def test_every_sweep_key_changes_something_or_is_refused(where):
    before, after = EDITS[where]
    assert effect(before)[0] != "refused"
    changed = effect(after)
    assert changed != effect(before), f"{'.'.join(where)} changed nothing"


@pytest.mark.parametrize("where, refused", [
    (("sweep", "file"), "sweep.file"), (("params", "values"), "params.m.values"),
    (("params", "count"), "params.m.count"), (("execution", "chunk_size"), "execution.chunk_size"),
])  # fmt: skip
def test_keys_outside_their_method_are_refused_by_name(where, refused):
    assert effect(EDITS[where][1]) == ("refused", refused)


def test_a_table_sweep_refuses_n(tmp_path):
    (tmp_path / "points.csv").write_text("m\n80\n90\n")
    raw = {"sweep": {"method": "table", "file": "points.csv", "n": 1}}
    with pytest.raises(ConfigError) as info:
        parse_config(raw, tmp_path / "t.toml")
    assert info.value.key == "sweep.n" and "one member per row" in str(info.value)


def test_width_is_refused_with_chunks():
    raw = edited(("execution", "batching"), "chunks")
    raw["execution"]["width"] = 64
    assert effect(raw) == ("refused", "execution.width")


def test_the_removed_chunked_engine_is_refused_saying_what_to_use():
    for execution, key in (({"batching": "chunks"}, "execution.batching"),
                           ({"chunk_size": 64}, "execution.chunk_size")):  # fmt: skip
        with pytest.raises(ConfigError) as info:
            parse_config({**BASE, "execution": execution})
        assert info.value.key == key and "removed" in str(info.value)
        assert "execution.width" in str(info.value) and "\n" not in str(info.value)


TARGET = """
[design]
kind = "target"
adjust = "C"
target_v_plateau = 0.061
fit = ["V0"]
starts = 3
seed = 0
max_steps = 30
[bounds.C]
low = 0.2e-6
high = 0.6e-6
[bounds.V0]
low = 4e-4
high = 1.2e-3
"""


@pytest.mark.parametrize("key, line", [
    ("kind", 'kind = "calibrate"'), ("fit", 'fit = ["V0", "sigma2"]'), ("starts", "starts = 2"),
    ("seed", "seed = 1"), ("max_steps", "max_steps = 20"), ("adjust", 'adjust = "sigma2"'),
    ("target_v_plateau", "target_v_plateau = 0.05"),
])  # fmt: skip
def test_every_design_key_changes_the_study_or_is_refused(tmp_path, key, line):
    assert set(_DESIGN_KEYS) >= {key}
    base = tmp_path / "base.toml"
    base.write_text(TARGET)
    original = dataclasses.asdict(load_design(base))
    text = "\n".join(line if row.startswith(f"{key} =") else row for row in TARGET.splitlines())
    path = tmp_path / "edited.toml"
    path.write_text(text)
    try:
        changed = dataclasses.asdict(load_design(path))
    except ConfigError:
        return  # refused with its key: the CLI's tests check the one line
    assert changed != original
