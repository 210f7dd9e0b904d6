"""Sweeps on Dask: real schedulers and worker processes on 127.0.0.1, compared to in-process."""

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from distributed import Client

from lugre_jax import SolverSettings
from lugre_jax.sweep import load_config, run_sweep
from lugre_jax.sweep.dask_executor import ChunkLostError, DaskExecutor, SchedulerError
from lugre_jax.sweep.executors import WORKER_XLA_FLAGS, InProcess
from lugre_jax.sweep.task import ChunkTask

DASK = str(Path(sys.executable).with_name("dask"))
START_TIMEOUT = 120  # s: a cold worker on a loaded 2-core machine; a bound on a hang only

# 24 members in 6 chunks of 4: enough chunks that a killed worker leaves work behind.
CONFIG = """
[sweep]
method = "sobol"
n = 24

[params.m]
low = 60.0
high = 100.0

[params.C]
low = 0.3e-6
high = 0.4e-6

[simulation]
t1 = 1.0

[execution]
chunk_size = 4
"""


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    path = tmp_path_factory.mktemp("config") / "sweep.toml"
    path.write_text(CONFIG)
    return load_config(path)


@pytest.fixture(scope="module")
def reference(config, tmp_path_factory):
    """The same sweep solved in this process."""
    out = tmp_path_factory.mktemp("in_process") / "out"
    return run_sweep(config, out, executor=InProcess(), progress=False, plots=False).table


def assert_same_table(actual, expected):
    assert list(actual.columns) == list(expected.columns)
    np.testing.assert_array_equal(actual["member"], expected["member"])
    assert actual["status"].tolist() == expected["status"].tolist()
    for name in expected.columns:
        if pd.api.types.is_float_dtype(expected[name]):
            # The same compiled solve on the same CPU: bitwise in practice; 1e-10 leaves room
            # for XLA's thread-count flags reordering a reduction, nothing more.
            np.testing.assert_allclose(
                actual[name], expected[name], rtol=1e-10, atol=0, equal_nan=True, err_msg=name
            )
        else:
            assert actual[name].tolist() == expected[name].tolist(), name


class Processes:
    """Dask schedulers and workers as subprocesses, SIGKILLed (all of them) on exit."""

    def __init__(self, root: Path):
        self.root = root
        self.started: list[subprocess.Popen] = []

    def _spawn(self, name: str, args: list[str], env=None) -> subprocess.Popen:
        log = open(self.root / f"{name}.log", "w")  # noqa: SIM115 (closed with the process)
        env = {**os.environ, **(env or {})}
        proc = subprocess.Popen([DASK, *args], stdout=log, stderr=subprocess.STDOUT, env=env)
        log.close()  # the child holds its own copy
        self.started.append(proc)
        return proc

    def scheduler(self, name: str = "scheduler", env=None) -> str:
        file = self.root / f"{name}.json"
        args = ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
        proc = self._spawn(name, [*args, "--scheduler-file", str(file)], env)
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(FileNotFoundError, json.JSONDecodeError, KeyError):
                return json.loads(file.read_text())["address"]
            time.sleep(0.1)
        raise RuntimeError(f"scheduler did not start; see {self.root / name}.log")

    def worker(self, address: str, name: str) -> subprocess.Popen:
        # No nanny: SIGKILL on this pid is the death of the worker, not a restart.
        args = ["worker", address, "--name", name, "--nthreads", "1", "--no-nanny"]
        args += ["--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60"]
        return self._spawn(name, [*args, "--local-directory", str(self.root / name)])

    def kill_all(self) -> None:
        for proc in reversed(self.started):
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=30)


@contextlib.contextmanager
def processes(root: Path):
    procs = Processes(root)
    try:
        yield procs
    finally:
        procs.kill_all()


def wait_for_workers(address: str, count: int) -> None:
    with Client(address, timeout=START_TIMEOUT, set_as_default=False) as client:
        client.wait_for_workers(count, timeout=START_TIMEOUT)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and two single-threaded workers, started like `dask` on a real cluster."""
    with processes(tmp_path_factory.mktemp("cluster")) as procs:
        address = procs.scheduler()
        procs.worker(address, "worker-0")
        procs.worker(address, "worker-1")
        wait_for_workers(address, 2)
        yield procs, address


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_local_cluster_matches_in_process(config, reference, tmp_path):
    with DaskExecutor("local:2") as executor:
        result = run_sweep(config, tmp_path / "out", executor=executor, progress=False,
                           plots=False)  # fmt: skip
        x64, flags = zip(*executor.client.run(_worker_runtime).values(), strict=True)
    assert_same_table(result.table, reference)
    described = result.run["executor"]
    assert described["kind"] == "dask" and described["cluster"] == "local:2"
    assert len(described["workers"]) == 2
    assert x64 == (True, True)
    assert all(WORKER_XLA_FLAGS in f for f in flags)


def _worker_runtime():
    import jax

    return jax.config.jax_enable_x64, os.environ.get("XLA_FLAGS", "")


def test_external_scheduler_matches_in_process(config, reference, cluster, tmp_path):
    _, address = cluster
    with DaskExecutor(address) as executor:
        result = run_sweep(config, tmp_path / "out", executor=executor, progress=False,
                           plots=False)  # fmt: skip
    assert_same_table(result.table, reference)
    described = result.run["executor"]
    assert described["scheduler"] == address and described["cluster"] == "external"
    assert len(described["workers"]) == 2


class KillWhenBusy:
    """An executor that SIGKILLs the `victim` worker once a first result is in and the victim
    holds a chunk; results pass through unchanged."""

    def __init__(self, executor: DaskExecutor, victim: subprocess.Popen, victim_name: str):
        self.executor, self.victim, self.victim_name = executor, victim, victim_name
        self.lost: list[str] = []  # chunks the victim held (running or assigned) when it died
        self.yielded: list[str] = []

    def map_unordered(self, fn, tasks, local=None):
        for result in self.executor.map_unordered(fn, tasks, local):
            if self.victim.poll() is None:
                self.lost = self._kill_when_busy()
            self.yielded.append(result.name)
            yield result

    def _kill_when_busy(self) -> list[str]:
        client = self.executor.client
        workers = client.scheduler_info(n_workers=-1)["workers"]
        (address,) = (a for a, w in workers.items() if w["name"] == self.victim_name)
        deadline = time.monotonic() + START_TIMEOUT
        while not (keys := client.processing([address])[address]):
            assert time.monotonic() < deadline, "the victim never got a chunk"
            time.sleep(0.01)
        os.kill(self.victim.pid, signal.SIGKILL)
        self.victim.wait(timeout=30)
        # Keys are f"{fn.__name__}-{chunk name}-{token}".
        return [key.removeprefix("solve_chunk-").rsplit("-", 1)[0] for key in keys]

    def close(self):
        self.executor.close()

    def terminate(self):
        self.executor.terminate()

    def describe(self):
        return self.executor.describe()


def test_sweep_survives_killed_worker(config, reference, cluster, tmp_path):
    procs, address = cluster
    victim = procs.worker(address, "victim")
    wait_for_workers(address, 3)
    with DaskExecutor(address) as dask:
        executor = KillWhenBusy(dask, victim, "victim")
        result = run_sweep(config, tmp_path / "out", executor=executor, progress=False,
                           plots=False)  # fmt: skip
    assert victim.returncode == -signal.SIGKILL
    assert executor.lost, "the victim died holding no chunk: nothing was tested"
    # Every chunk came back exactly once, those that died with the victim included.
    assert sorted(executor.yielded) == sorted(result.store.done())
    assert len(executor.yielded) == result.run["chunks"] == 6
    assert set(executor.lost) <= set(executor.yielded)
    assert_same_table(result.table, reference)


def test_unreachable_scheduler_raises_promptly():
    address = f"tcp://127.0.0.1:{free_port()}"  # closed: nothing listens there
    start = time.monotonic()
    with pytest.raises(SchedulerError, match=re.escape(address)):
        DaskExecutor(address, connect_timeout=2.0)
    assert time.monotonic() - start < 30  # a hang guard, not a performance assertion


def test_silent_listener_raises_promptly():
    # Something that is not Dask accepts the connection and says nothing (a dashboard port,
    # dask/distributed#8071): `Client` alone would wait forever.
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()  # the kernel completes the TCP handshake; nobody ever answers
        address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"
        start = time.monotonic()
        with pytest.raises(SchedulerError, match=re.escape(address)):
            DaskExecutor(address, connect_timeout=2.0)
        assert time.monotonic() - start < 30  # a hang guard


def test_worker_address_is_not_a_scheduler(cluster):
    _, address = cluster
    with Client(address, timeout=START_TIMEOUT, set_as_default=False) as client:
        worker = next(iter(client.scheduler_info(n_workers=-1)["workers"]))
    with pytest.raises(SchedulerError, match="is a Dask Worker, not a scheduler"):
        DaskExecutor(worker)


@pytest.mark.parametrize("address", ["local:abc", "local:0", "foo://x", "tcp://127.0.0.1"])
def test_malformed_scheduler_address_raises(address):
    with pytest.raises(SchedulerError, match=re.escape(address)):
        DaskExecutor(address)


def test_scheduler_without_workers_raises(tmp_path):
    with processes(tmp_path) as procs:
        address = procs.scheduler()
        with pytest.raises(SchedulerError, match="no workers"):
            DaskExecutor(address, connect_timeout=1.0)


def test_chunk_that_kills_every_worker_raises(tmp_path):
    # No second chances (allowed-failures = 0): one death and Dask gives the chunk up.
    with processes(tmp_path) as procs:
        address = procs.scheduler(env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"})
        procs.worker(address, "worker")
        poison = ChunkTask("poison", np.arange(1), {}, {}, SolverSettings(), 1)
        with DaskExecutor(address, connect_timeout=START_TIMEOUT) as executor:
            with pytest.raises(ChunkLostError, match="poison"):
                list(executor.map_unordered(lambda task: os._exit(1), [poison]))


def test_cli_unreachable_scheduler_exits_2_and_writes_nothing(tmp_path, capsys):
    import socket

    from lugre_jax import cli

    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = tmp_path / "c.toml"
    config.write_text('[sweep]\nmethod="random"\nn=4\n[params.m]\nlow=60.0\nhigh=90.0\n')
    out = tmp_path / "out"
    rc = cli.main(
        ["sweep", str(config), "--out", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"127.0.0.1:{port}" in err
    assert not out.exists()
