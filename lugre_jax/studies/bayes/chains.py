"""Where a Bayesian calibration's chains run: here, or a group of them per process.

A chain is a sequential loop of solves: one core's work. Vmapped together in one process
the chains also wait for each other, since an iteration costs as many solves as its
longest tree (`member_solves` against `gradient_evaluations` in design.json). So with
`[design] workers = N` (default: one per core this process may use, at most one per
chain) the chains are split into N groups of consecutive chains, each sampled in a
process of its own by `sampler.sample_chains`, vmapped together there, and the draws are
joined in chain order. Every chain has the key and the start it has among all the
config's chains, wherever it runs, so a group draws the same in any process
(tests/test_bayes.py). Another N groups the chains otherwise, and the batched solve's
values change in the last bit with its width (other machine code), which NUTS turns into
other draws of the same posterior: the same config and N give the same draws.

The processes are spawned, not forked (JAX has started threads here), set up by
`runtime.configure` with this process's compilation cache (so a group compiles what
another group or an earlier run compiled only once), and they die with this process. As
with any spawned process, a script that samples must do so under `if __name__ ==
"__main__":` (the children import the script's main module).
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import time
from typing import Any

import numpy as np

from ... import interrupts
from ...errors import UsageError
from ...execution import processes
from .config import BayesConfig
from .model import Solves
from .sampler import sample_chains

# Per-draw arrays, joined along the chain axis; the scalars below add up.
_PER_CHAIN = ("z", "lp", "diverging", "n_steps", "tree_depth", "acceptance_rate", "energy",
              "step_size")  # fmt: skip
_SUMMED = ("gradient_evaluations", "member_solves")


class ChainsFailed(UsageError):
    """A process sampling a group of chains died (killed, or out of memory)."""


def sample(config: BayesConfig, solves: Solves | None = None) -> dict[str, Any]:
    """Run the chains: warmup (per chain) and draws. On `config.workers` processes
    (a group of chains each, vmapped together there), or here, every chain
    vmapped together, when it is 0 or 1 or `solves` (compiled in this process) is given.

    **Returns:** the draws in z (chains, draws, dim), the sampler's statistics per draw,
    gradient evaluations, and the compile and sampling seconds.
    """
    chain_groups = groups(config.chains, workers(config))
    if solves is not None or len(chain_groups) == 1:
        solves = Solves(config) if solves is None else solves
        return {**sample_chains(config, range(config.chains), solves), "solves": solves,
                "workers": 0}  # fmt: skip
    return sample_in_processes(config, chain_groups)


def usable_cores() -> int:
    return len(processes.usable_cpus()) or os.cpu_count() or 1


def workers(config) -> int:
    """The processes `config`'s chains run on: `config.workers`, or one per usable core and
    at most one per chain; 0 (this process) on one core."""
    if config.workers is not None:
        return min(config.workers, config.chains)
    count = min(usable_cores(), config.chains)
    return count if count > 1 else 0


def groups(chains: int, count: int) -> list[list[int]]:
    """`chains` split into `count` groups of consecutive chains, sizes differing by one at
    most (larger first); one group of all when `count` is 0 or 1."""
    count = max(1, min(count, chains))
    return [part.tolist() for part in np.array_split(np.arange(chains), count)]


def _set_up(cache_dir: str | None) -> None:
    processes.die_with_parent()
    from ... import runtime

    runtime.configure(cache_dir, cache=cache_dir is not None)


def _sample_group(config: BayesConfig, chains: list[int]) -> dict[str, Any]:
    return sample_chains(config, chains, Solves(config))


def sample_in_processes(config, chain_groups: list[list[int]]) -> dict[str, Any]:
    """`sample`'s result, each group of chains sampled in a spawned process.
    `compile_seconds` is the slowest group's, `sampling_seconds` and `solve_seconds` those
    of the group slowest to sample (they run at once);
    `processes_seconds` the whole parallel part, the processes' start-up included."""
    import jax

    cache_dir = jax.config.jax_compilation_cache_dir
    start = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    pool = None
    try:
        with interrupts.children(tracker=True):  # Ctrl-C is this process's: it stops them
            pool = concurrent.futures.ProcessPoolExecutor(len(chain_groups), mp_context=context,
                                                          initializer=_set_up,
                                                          initargs=(cache_dir,))  # fmt: skip
            futures = [pool.submit(_sample_group, config, group) for group in chain_groups]
        parts = [future.result() for future in futures]
    except concurrent.futures.process.BrokenProcessPool as error:
        raise ChainsFailed(f"a process sampling chains died ({error}); set [design] "
                           f"workers = 0 to sample in this process") from None  # fmt: skip
    except BaseException:  # Ctrl-C: the chains are stopped, not waited for
        for process in list(pool._processes.values()) if pool is not None else ():
            process.terminate()
        raise
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    joined: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in _PER_CHAIN}
    joined.update({k: sum(p[k] for p in parts) for k in _SUMMED})
    joined["compile_seconds"] = max(p["compile_seconds"] for p in parts)
    slowest = max(parts, key=lambda p: p["sampling_seconds"])
    joined["sampling_seconds"] = slowest["sampling_seconds"]
    joined["solve_seconds"] = slowest["solve_seconds"]
    joined["processes_seconds"] = time.perf_counter() - start
    joined["batch"] = max(p["batch"] for p in parts)
    joined["workers"] = len(chain_groups)
    return joined
