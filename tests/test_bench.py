"""`lugre-jax bench --quick`: a smoke test that every peer runs and the report is written
from what ran; no timing is asserted."""

import json
import math

from lugre_jax import bench, cli


def test_bench_sections_match_the_cli():
    parser = cli.build_parser()
    (action,) = [a for a in parser._subparsers._group_actions[0].choices["bench"]._actions
                 if a.dest == "only"]  # fmt: skip
    assert tuple(action.choices) == bench.SECTIONS


def test_bench_quick_runs_every_peer(tmp_path):
    argv = ["bench", "--quick", "--only", "endtoend", "--only", "solvers", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    result = json.loads((tmp_path / "bench.json").read_text())
    solvers = result["solvers"]
    groups = {row["group"] for row in solvers["rows"]}
    assert {"slots", "chunks", "scipy Radau", "scipy BDF", "scipy LSODA",
            "CVODES serial"} <= groups  # fmt: skip
    (default,) = [row for row in solvers["rows"] if row.get("default")]  # the sweep defaults
    assert default["group"] == "slots" and "rtol=1e-06" in default["name"]
    assert 1.0 <= default["lockstep"]  # slot-steps can never be fewer than the members' own
    for row in solvers["rows"]:
        assert math.isfinite(row["err_vs_reference_max"]), row["name"]
        assert row["members_per_s"] > 0
        # Every solver at rtol ≤ 1e-6 agrees with the tight reference to well under 1e-3.
        assert row["err_vs_reference_max"] < 1e-3, row["name"]
    side = solvers["side_by_side"]  # one round of the slot loop against its peers
    assert side["rounds"] == 1 and len(side["seconds"]["engine"]) == 1
    assert any(name.startswith("CVODES rtol=") for name in side["speedup"])

    # End to end: the CLI against the peer script, same members, and their tables agree.
    endtoend = result["endtoend"]
    for kind in ("plain", "sensitivity"):
        (row,) = endtoend[kind]
        assert row["ratio"] > 0 and row["lugre_jax"]["seconds"] > row["lugre_jax"]["solve_s"]
        assert row["agreement"]["v_plateau_max_rel"] < 1e-4
    assert endtoend["sensitivity"][0]["agreement"]["elasticity_max_abs_diff"] < 1e-3
    assert (tmp_path / "work_precision.png").exists() and (tmp_path / "end_to_end.png").exists()
    assert "| d v_plateau / d(m, C, E, σ0) |" in (tmp_path / "bench.md").read_text()

    # `--render --readme` regenerates the README block from bench.json, and only that block.
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- bench:begin -->\nstale\n<!-- bench:end -->\noutro\n")
    argv = ["bench", "--render", "--out", str(tmp_path), "--readme", str(readme)]
    assert cli.main(argv) == 0
    text = readme.read_text()
    assert text.startswith("intro\n<!-- bench:begin -->\nMachine: ")
    assert text.endswith("<!-- bench:end -->\noutro\n") and "stale" not in text
    assert "**End to end**" in text and f"| plain | {row['members']:,} |" in text
    readme.write_text("no markers\n")
    assert cli.main(argv) == 2
