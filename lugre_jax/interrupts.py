"""Ctrl-C where the program can stop: one mechanism for every long command.

A SIGINT handled by Python raises `KeyboardInterrupt` in the main thread at the next
bytecode, wherever that is: in a garbage-collector callback of JAX (which prints
"Exception ignored in ..."), in a finalizer, half-way through an import or through
writing a file; and the C handler may run in any thread that has not blocked the
signal, JAX's and XLA's among them. So `install` (the CLI's first step):

- blocks SIGINT in the main thread before any other thread exists: every thread started
  later (JAX's, XLA's, a progress bar's, Dask's) inherits the blocked signal, and one
  thread of this module alone takes it (`sigwait`);
- that thread asks the main thread to stop, by a signal sent to that thread alone
  (`WAKE`: it also ends a wait the main thread is in, as Ctrl-C would), whose handler
  raises `KeyboardInterrupt` only where the code can unwind: not in a garbage-collector
  callback, a finalizer, an import or a file being written (`_can_unwind`). Elsewhere
  the request is made again every `RETRY` seconds until it lands where it can; one that
  still reaches a place that cannot raise it (a finalizer, an extension's callback that
  reports the exception and goes on) is not reported, and is made again (`_again`).

Child processes inherit the blocked signal across fork and exec, so a Ctrl-C to the
terminal's process group never reaches the local pool's workers, the Bayes chains'
processes or local Dask workers: their parent stops them in order. A process starter
starts them inside `children()`, which blocks the signal in the calling thread for the
start whether or not `install` was called (multiprocessing unblocks it in the thread
that starts its resource tracker).

This module imports only the standard library: it is the first thing the CLI runs.
"""

from __future__ import annotations

import contextlib
import gc
import signal
import sys
import threading
import time
import weakref
from collections.abc import Iterator

# The signal by which the watching thread wakes the main thread: sent to that thread alone
# (`pthread_kill`), never to the process; unblocked everywhere, it is never sent to others.
WAKE = signal.SIGUSR2
RETRY = 0.02  # s: how soon a request that could not land is made again
# s: a second Ctrl-C this long after the first raises again (the first may have been
# swallowed); sooner, the program is stopping already and finishes doing so.
STOP_SECONDS = 5.0
# Functions during which a file is being written: the interrupt waits for them to return,
# so that a file is left whole or not at all (PNGs, CSVs, JSON and NetCDF files).
_WRITERS = frozenset({"savefig", "print_figure", "write_text", "write_bytes", "to_csv",
                      "to_netcdf", "to_parquet", "write_table", "dump"})  # fmt: skip
_SIGINT = {signal.SIGINT}


class _State:
    installed = False
    mask: set = set()  # the main thread's signal mask before `install`
    pending = False  # a Ctrl-C not raised yet
    raised_at: float | None = None  # when the last KeyboardInterrupt was raised


def install() -> None:
    """Handle Ctrl-C as the module docstring says; call it from the main thread before
    any other thread is started. Idempotent. A process that was started with SIGINT
    ignored (a background job, `nohup`) keeps ignoring it."""
    if _State.installed or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        return
    _State.installed = True
    _State.mask = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGINT)
    signal.signal(signal.SIGINT, _handler)
    signal.signal(WAKE, _handler)
    unraisable, excepthook = sys.unraisablehook, sys.excepthook

    def ignored(hook_args) -> None:
        if issubclass(hook_args.exc_type, KeyboardInterrupt):
            _again()
            return
        unraisable(hook_args)

    def printed(kind, value, traceback) -> None:  # an extension's, which then goes on
        if issubclass(kind, KeyboardInterrupt):
            _again()
            return
        excepthook(kind, value, traceback)

    sys.unraisablehook, sys.excepthook = ignored, printed
    main = threading.main_thread().ident
    threading.Thread(target=_watch, args=(main,), name="lugre-jax-interrupts",
                     daemon=True).start()  # fmt: skip


def _again() -> None:
    """A `KeyboardInterrupt` landed where Python cannot raise it (it was reported instead,
    and the program goes on): make the request again."""
    _State.pending = True
    _State.raised_at = None


def _watch(main: int) -> None:
    """The thread that takes SIGINT: ask the main thread to stop, again while it has not."""
    while True:
        if _State.pending:
            got = signal.sigtimedwait(_SIGINT, RETRY)
        else:
            got = signal.sigwait(_SIGINT)
        if got is not None:
            _State.pending = True
        if _State.pending:
            signal.pthread_kill(main, WAKE)


def _handler(signum, frame) -> None:
    """The main thread's SIGINT handler (also run for a signal that reached the main
    thread directly, where something unblocked it)."""
    _State.pending = True
    if not _can_unwind(frame):
        return  # the watcher asks again in RETRY s
    _State.pending = False
    now = time.monotonic()
    if _State.raised_at is not None and now - _State.raised_at < STOP_SECONDS:
        return  # stopping already
    _State.raised_at = now
    raise KeyboardInterrupt


def _can_unwind(frame) -> bool:
    """Whether a `KeyboardInterrupt` raised in `frame` unwinds the program cleanly."""
    callbacks = {getattr(callback, "__code__", None) for callback in gc.callbacks}
    while frame is not None:
        code = frame.f_code
        if (code in callbacks or code.co_name == "__del__" or code.co_name in _WRITERS
                or code.co_filename.startswith("<frozen importlib")
                or code.co_filename == weakref.__file__):  # fmt: skip
            return False
        frame = frame.f_back
    return True


def before_exec() -> None:
    """This process is about to become another program (`os.execve`, which keeps the
    signal mask): give it Ctrl-C as this process had it before `install`."""
    if _State.installed:
        signal.pthread_sigmask(signal.SIG_SETMASK, _State.mask)


@contextlib.contextmanager
def children(*, tracker: bool = False) -> Iterator[None]:
    """Start child processes in this block: they begin with SIGINT blocked (and keep it
    so across exec), whatever this thread's mask was; the mask is restored after.

    `tracker`: the block uses multiprocessing's locks or queues (a `ProcessPoolExecutor`):
    start its resource tracker first, which would unblock SIGINT in this thread within.
    """
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, ())
    if tracker:
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, _SIGINT)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
