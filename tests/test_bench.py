"""`lugre-jax bench --quick`: a smoke test that every peer runs; no timing is asserted."""

import json
import math

from lugre_jax import cli


def test_bench_quick_runs_every_peer(tmp_path, capsys):
    assert cli.main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "bench.json").read_text())
    groups = {row["group"] for row in result["rows"]}
    assert {"FusedKvaerno3", "ordering off", "naive", "loop", "scipy Radau", "scipy BDF",
            "scipy LSODA", "CVODES serial"} <= groups  # fmt: skip
    (default,) = [row for row in result["rows"] if row.get("default")]  # the sweep defaults
    assert default["name"] == "lugre-jax engine FusedKvaerno3 rtol=1e-06"
    assert result["sensitivity"] is None  # the full run only
    steal = result["cpu_steal_fraction"]  # Linux: measured; elsewhere None
    assert steal is None or 0 <= steal <= 1
    side = result["side_by_side"]  # one round of the engine against serial CVODES
    assert side["rounds"] == 1 and len(side["seconds"]["engine"]) == 1
    (peer,) = side["speedup"]
    assert peer.startswith("CVODES rtol=") and peer.endswith("serial")
    assert side["speedup_median"][peer] > 0
    for row in result["rows"]:
        assert math.isfinite(row["err_vs_reference_max"]), row["name"]
        assert row["members_per_s"] > 0
        # Every solver at rtol ≤ 1e-6 agrees with the tight reference to well under 1e-3.
        assert row["err_vs_reference_max"] < 1e-3, row["name"]
    assert (tmp_path / "work_precision.png").exists() and (tmp_path / "bench.md").exists()

    # `--render --readme` regenerates the README block from bench.json, and only that block.
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- bench:begin -->\nstale\n<!-- bench:end -->\noutro\n")
    argv = ["bench", "--render", "--out", str(tmp_path), "--readme", str(readme)]
    assert cli.main(argv) == 0
    text = readme.read_text()
    assert text.startswith("intro\n<!-- bench:begin -->\nMachine: ")
    assert text.endswith("<!-- bench:end -->\noutro\n") and "stale" not in text
    assert result["rows"][0]["name"] in text and "**Side by side** (1 alternating" in text
    readme.write_text("no markers\n")
    assert cli.main(argv) == 2
