"""The sweep's progress bar (tqdm, on stderr; a widget in a Jupyter notebook), which says
what it waits for before the first members come back: a solve being compiled, or the
workers starting.

A process that traces and compiles a solve holds the lock on its export in the cache
(`compiled.exported`, `cache.lock_file`) for the whole of it, and nobody else does: so
a lock of this source version held while no member has come back means a compile (this
machine's workers, or this process with `workers = 0`; a Dask cluster's are not seen).
The bar's rate is the mean since the bar appeared (tqdm's `smoothing = 0`), the whole
run's rate; the line printed at the end names it beside the solving rate.
"""

from __future__ import annotations

import contextlib
import fcntl
import sys
import threading
from pathlib import Path

from .. import cache

COMPILING = "compiling the solve (first run of this configuration)"
STARTING = "starting: workers, first members"
POLL_SECONDS = 0.5


def compiling(export_dir: Path | None, tag: str) -> bool:
    """Whether a process holds the lock of an export of source version `tag` in
    `export_dir`: tracing or compiling it."""
    if export_dir is None or not export_dir.is_dir():
        return False
    for lock in cache.locks(export_dir, tag):
        with contextlib.suppress(OSError), open(lock, "rb") as handle:
            try:  # shared and non-blocking: a holder's exclusive lock refuses it
                fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(handle, fcntl.LOCK_UN)
    return False


def _bar_class():
    """tqdm.auto's bar in a Jupyter kernel (a widget, where ipywidgets is installed), else
    the plain bar: tqdm.auto imports asyncio, which a terminal's sweep need not wait for."""
    if "ipykernel" in sys.modules:
        from tqdm.auto import tqdm
    else:
        from tqdm import tqdm
    return tqdm


class Progress:
    """A bar of `total` members, `initial` of them done already; nothing when disabled."""

    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = None
        self._first = threading.Event()
        if not enabled:
            return
        self.bar = _bar_class()(total=total, initial=initial, unit="member", desc=STARTING,
                                dynamic_ncols=True, smoothing=0)  # fmt: skip
        threading.Thread(target=self._watch, name="lugre-jax-progress", daemon=True).start()

    def _watch(self) -> None:
        """Until the first members come back: say whether a solve is being compiled."""
        export_dir, tag = cache.export_dir(), cache.source_tag()
        shown = STARTING
        while not self._first.wait(POLL_SECONDS):
            text = COMPILING if compiling(export_dir, tag) else STARTING
            if text != shown and not self._first.is_set():
                shown = text
                self.bar.set_description_str(text)  # redraws the bar

    def update(self, n: int) -> None:
        if self.bar is not None:
            if not self._first.is_set():
                self._first.set()
                self.bar.set_description_str("sweep", refresh=False)
            self.bar.update(n)

    def close(self) -> None:
        self._first.set()
        if self.bar is not None:
            self.bar.close()
