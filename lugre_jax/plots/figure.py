"""What the figures share: their panels, their finish and their file."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt


def save(fig, path: str | Path, *, tight: bool = True, fast: bool = False) -> Path:
    """`fast`: for a figure on the path of every sweep, PNG compression level 1 (6 is the
    default: a file ~1.5× as large, written in a fraction of the time)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:  # measures every label's extent: ~0.3 s for a figure of six panels
        fig.tight_layout()
    fig.savefig(path, dpi=120, pil_kwargs={"compress_level": 1} if fast else None)
    plt.close(fig)
    return path


def panels(rows: int, cols: int, size: tuple[float, float]):
    """A figure of `rows` × `cols` axes, always as a 2-D array."""
    fig, axes = plt.subplots(rows, cols, figsize=size, squeeze=False)
    return fig, axes


def finish(fig, axes, title: str, path: Path) -> Path:
    """Every panel gridded, the title set, the figure saved to `path`."""
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return save(fig, path)
