"""Redraw the paper's figures and its Table 1 plateau, and state where the paper
disagrees with itself (docs/model.md)."""

from __future__ import annotations

from . import arguments


def add(sub) -> None:
    rep = arguments.command(sub, "reproduce", "the paper's figures and tables, and where they "
                            "differ", __doc__, run)  # fmt: skip
    arguments.add_out(rep, "results/paper")


def run(args) -> int:
    from ..experiments.reproduce import reproduce

    summary = reproduce(args.out)
    plateau = 1e3 * summary["table1_steady_plateau_m_per_s"]
    print(
        f"wrote {args.out}: plateau (Table 1) {plateau:.3f} mm/s, paper 61 mm/s; "
        f"C for 61 mm/s = {summary['C_for_reported_plateau']:.4g}"
    )
    return 0
