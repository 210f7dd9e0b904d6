"""Sweeps on Dask: real schedulers and worker processes on 127.0.0.1, compared to in-process."""

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from distributed import Client, Security

from lugre_jax.execution.dask_executor import DaskExecutor, SchedulerError
from lugre_jax.execution.executors import InProcess
from lugre_jax.runtime import SOLVER_XLA_FLAGS
from lugre_jax.studies.sweep_outputs import run_sweep
from lugre_jax.sweep import load_config

DASK = str(Path(sys.executable).with_name("dask"))
START_TIMEOUT = 120  # s: a cold worker on a loaded 2-core machine; a bound on a hang only

# 24 members in 6 segments of 4: enough tasks that a killed worker leaves work behind.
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
segment = 4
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

    def _spawn(self, name: str, args: list[str], env=None, dask: bool = True,
               unset=()) -> subprocess.Popen:  # fmt: skip
        """A process with this one's environment, `env` added and the names `unset` removed."""
        log = open(self.root / f"{name}.log", "w")  # noqa: SIM115 (closed with the process)
        env = {k: v for k, v in {**os.environ, **(env or {})}.items() if k not in unset}
        command = [DASK, *args] if dask else args
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
        log.close()  # the child holds its own copy
        self.started.append(proc)
        return proc

    def scheduler(self, name: str = "scheduler", env=None, tls=None) -> str:
        """`tls`: (CA, certificate, key): a scheduler that takes TLS only."""
        file = self.root / f"{name}.json"
        args = ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
        if tls is not None:
            args += ["--protocol", "tls", *(str(arg) for pair in zip(
                ("--tls-ca-file", "--tls-cert", "--tls-key"), tls, strict=True) for arg in pair)]
        proc = self._spawn(name, [*args, "--scheduler-file", str(file)], env)
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(FileNotFoundError, json.JSONDecodeError, KeyError):
                return json.loads(file.read_text())["address"]
            time.sleep(0.1)
        raise RuntimeError(f"scheduler did not start; see {self.root / name}.log")

    def worker(self, address: str, name: str, *, nanny: bool = False, plain: bool = False,
               env=None) -> subprocess.Popen:  # fmt: skip
        """A worker as a user starts one: `lugre-jax worker` (or, `plain`, a bare
        `dask worker`). No nanny by default: SIGKILL on this pid is the worker's death."""
        options = ["--name", name, "--host", "127.0.0.1", "--no-dashboard",
                   "--death-timeout", "60", "--local-directory", str(self.root / name)]
        options += [] if nanny else ["--no-nanny"]
        if plain:
            return self._spawn(name, ["worker", address, "--nthreads", "1", *options], env)
        command = [sys.executable, "-m", "lugre_jax.cli", "worker", address, "--", *options]
        return self._spawn(name, command, env, dask=False)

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
    """A scheduler and two workers started with `lugre-jax worker`, each with a cache
    directory of its own, empty: as two machines of a real cluster. Their cores' locks in a
    temporary directory of their own (`dask_preload.claim_core`), apart from any other
    lugre-jax worker of this machine's."""
    root = tmp_path_factory.mktemp("cluster")
    with processes(root) as procs:
        address = procs.scheduler()
        for i in range(2):
            procs.worker(address, f"worker-{i}", env={"LUGRE_JAX_CACHE": str(root / f"cache-{i}"),
                                                      "TMPDIR": str(root)})  # fmt: skip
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
    assert all(SOLVER_XLA_FLAGS in f for f in flags)
    assert described["worker_problems"] == {}


def test_local_worker_killed_is_replaced(config, reference, tmp_path, monkeypatch):
    """local:1 whose only worker is killed (SIGKILL) on its way into a segment: the zygote
    forks a new one, as Dask's nanny would, and the scheduler reruns the segment there."""
    marker = tmp_path / "killed"
    monkeypatch.setenv("LUGRE_JAX_TEST_KILL_ON_MEMBER", f"5:{marker}")
    with DaskExecutor("local:1") as executor:
        first = set(executor.client.scheduler_info()["workers"])
        result = run_sweep(config, tmp_path / "out", executor=executor, progress=False,
                           plots=False)  # fmt: skip
        now = set(executor.client.scheduler_info()["workers"])
    assert marker.exists(), "no worker was killed: nothing was tested"
    assert len(now) == 1 and not now & first
    assert_same_table(result.table, reference)


def _worker_runtime():
    import jax

    return jax.config.jax_enable_x64, os.environ.get("XLA_FLAGS", "")


def test_external_scheduler_matches_in_process(config, reference, cluster, tmp_path):
    """Workers on two "machines" (their own, empty caches): one of them traces the solve,
    the other fetches it through the scheduler; both compile it into their own cache."""
    _, address = cluster
    with DaskExecutor(address) as executor:
        result = run_sweep(config, tmp_path / "out", executor=executor, progress=False,
                           plots=False)  # fmt: skip
    assert_same_table(result.table, reference)
    described = result.run["executor"]
    assert described["scheduler"] == address and described["cluster"] == "external"
    assert len(described["workers"]) == 2 and described["worker_problems"] == {}
    if len(os.sched_getaffinity(0)) >= 2:  # each pinned to a core of its own
        cores = list(described["cores"].values())
        assert None not in cores and len(set(cores)) == 2, described["cores"]
    origins = [o for solves in described["solves"].values() for o in solves.values()
               if o not in ("file", "executable")]  # fmt: skip
    assert sorted(origins) == ["shared", "traced"], described["solves"]


class KillWhenBusy:
    """An executor that SIGKILLs the `victim` worker once a first result is in and the victim
    holds a segment; results pass through unchanged."""

    def __init__(self, executor: DaskExecutor, victim: subprocess.Popen, victim_name: str):
        self.executor, self.victim, self.victim_name = executor, victim, victim_name
        self.lost: list[str] = []  # task keys the victim held (running or assigned)
        self.yielded: list[int] = []  # members, as their rows came back

    def run(self, spec, segments):
        for rows in self.executor.run(spec, segments):
            if self.victim.poll() is None:
                self.lost = self._kill_when_busy()
            self.yielded += rows.columns["member"].tolist()
            yield rows

    def _kill_when_busy(self) -> list[str]:
        client = self.executor.client
        workers = client.scheduler_info(n_workers=-1)["workers"]
        (address,) = (a for a, w in workers.items() if w["name"] == self.victim_name)
        deadline = time.monotonic() + START_TIMEOUT
        while not (keys := client.processing([address])[address]):
            assert time.monotonic() < deadline, "the victim never got a segment"
            time.sleep(0.01)
        os.kill(self.victim.pid, signal.SIGKILL)
        self.victim.wait(timeout=30)
        return list(keys)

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
    assert executor.lost, "the victim died holding no segment: nothing was tested"
    # Every member came back exactly once, those that died with the victim included.
    assert sorted(executor.yielded) == list(range(24))
    assert_same_table(result.table, reference)


CLAIM = """
import sys
from lugre_jax.execution.dask_preload import claim_core
print(claim_core(sys.argv[1]), flush=True)
sys.stdin.read()  # holds its core until its stdin closes
"""


def test_workers_claim_a_core_each(tmp_path):
    """`claim_core`: processes pinned to distinct cores while any is free, the next one
    unpinned, and a dead one's core free for the next (the OS releases its lock)."""
    def claim():
        proc = subprocess.Popen([sys.executable, "-c", CLAIM, str(tmp_path)], text=True,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # fmt: skip
        core = proc.stdout.readline().strip()
        return proc, None if core == "None" else int(core)

    cpus = sorted(os.sched_getaffinity(0))
    holders = [claim() for _ in cpus]
    try:
        assert sorted(core for _, core in holders) == cpus
        extra, core = claim()
        holders.append((extra, core))
        assert core is None
        first, freed = holders[0]
        first.kill()
        first.wait()
        again, core = claim()
        holders.append((again, core))
        assert core == freed
        pinned = os.sched_getaffinity(again.pid)  # its main thread's
        assert pinned == {freed}
    finally:
        for proc, _ in holders:
            proc.kill()
            proc.wait()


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


def test_member_that_kills_every_worker_fails_alone(config, reference, tmp_path):
    """No second chances (allowed-failures = 0): a segment whose worker dies is given up by
    Dask at once, solved again in halves, down to the member that kills its worker, which
    gets status solver_failed; the others are solved."""
    with processes(tmp_path) as procs:
        address = procs.scheduler(env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"})
        # With a nanny: each death is followed by a fresh worker.
        procs.worker(address, "worker", nanny=True,
                     env={"LUGRE_JAX_TEST_KILL_ON_MEMBER": "5"})  # fmt: skip
        wait_for_workers(address, 1)
        with DaskExecutor(address, connect_timeout=START_TIMEOUT) as executor:
            table = run_sweep(config, tmp_path / "out", executor=executor, progress=False,
                              plots=False).table  # fmt: skip
    assert table.loc[5, "status"] == "solver_failed"
    others = table.drop(index=5)
    assert set(others["status"]) == {"ok"}
    np.testing.assert_allclose(others["v_plateau"], reference["v_plateau"].drop(index=5),
                               rtol=1e-10)  # fmt: skip


def test_workers_set_up_wrongly_are_named(config, tmp_path, capsys):
    """A bare `dask worker` (two threads, no lugre-jax preload) that imported JAX and
    equinox before the sweep's set-up could set their environment (here: a preload of its
    own) is named with what it lacks, on stderr and in run.json; the sweep still runs. (A
    bare worker that has not imported them is set up by the sweep's plugin: only its
    threads are named.)"""
    from lugre_jax import cli

    early = tmp_path / "imports_jax_early.py"
    early.write_text("import equinox  # noqa: F401\nimport jax  # noqa: F401\n")
    with processes(tmp_path) as procs:
        address = procs.scheduler()
        procs._spawn("bare", ["worker", address, "--nthreads", "2", "--no-nanny", "--host",
                              "127.0.0.1", "--no-dashboard", "--preload", str(early)],
                     unset=("EQX_ON_ERROR", "XLA_FLAGS"))  # fmt: skip
        wait_for_workers(address, 1)
        path = tmp_path / "c.toml"
        path.write_text(CONFIG)
        out = tmp_path / "out"
        assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress", "--no-plots",
                         "--scheduler", address]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert "EQX_ON_ERROR" in err and "XLA_FLAGS lacks" in err and "2 threads" in err, err
    problems = json.loads((out / "run.json").read_text())["executor"]["worker_problems"]
    assert len(problems) == 1 and len(next(iter(problems.values()))) == 3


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


def test_cli_local_cluster_sweep(config, reference, tmp_path):
    """`lugre-jax sweep --scheduler local:2`: the workers' zygote starts before the config
    is read; the table is the in-process one, the run records its cluster."""
    from lugre_jax import cli

    out = tmp_path / "out"
    rc = cli.main(["sweep", str(config.path), "--out", str(out), "--scheduler", "local:2",
                   "--no-plots", "--no-progress"])  # fmt: skip
    assert rc == 0
    assert_same_table(pd.read_parquet(out / "results.parquet"), reference)
    run = json.loads((out / "run.json").read_text())
    assert run["executor"]["cluster"] == "local:2" and len(run["executor"]["workers"]) == 2


def test_cli_local_cluster_bad_config_exits_2(tmp_path, capsys):
    """A config error after the zygote started: one line, exit 2, the zygote gone."""
    import psutil

    from lugre_jax import cli

    config = tmp_path / "c.toml"
    config.write_text('[sweep]\nmethod="random"\nn=4\n[params.nope]\nlow=1.0\nhigh=2.0\n')
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    rc = cli.main(["sweep", str(config), "--out", str(tmp_path / "out"), "--scheduler",
                   "local:2"])  # fmt: skip
    assert rc == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    left = {p.pid for p in psutil.Process().children(recursive=True)} - before
    assert not left


# --- TLS: a cluster only the holders of its CA's certificates can use ------------------


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def make_certificates(root: Path, name: str, ca: str = "ca") -> tuple[Path, Path]:
    """A certificate and key for `name` signed by the CA `ca` (made first if missing), as
    docs/sweeps.md makes them: self-signed, for 127.0.0.1."""
    if not (root / f"{ca}.pem").exists():
        _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                 "-subj", f"/CN=lugre-jax test {ca}", "-keyout", f"{ca}.key",
                 "-out", f"{ca}.pem", cwd=root)  # fmt: skip
    (root / f"{name}.ext").write_text("subjectAltName = IP:127.0.0.1\n")
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={name}",
             "-keyout", f"{name}.key", "-out", f"{name}.csr", cwd=root)  # fmt: skip
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
             "-CAcreateserial", "-days", "1", "-extfile", f"{name}.ext",
             "-out", f"{name}.pem", cwd=root)  # fmt: skip
    return root / f"{name}.pem", root / f"{name}.key"


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """A TLS-only scheduler on 127.0.0.1 and a `lugre-jax worker` left to choose where it
    listens (no --host); certificates of one self-signed CA for each, and for the client."""
    if shutil.which("openssl") is None:
        pytest.skip("needs the openssl command to make the test CA")
    root = tmp_path_factory.mktemp("tls")
    scheduler_cert, scheduler_key = make_certificates(root, "scheduler")
    worker_cert, worker_key = make_certificates(root, "worker")
    client = make_certificates(root, "client")
    ca = root / "ca.pem"
    with processes(root) as procs:
        address = procs.scheduler(tls=(ca, scheduler_cert, scheduler_key))
        assert address.startswith("tls://127.0.0.1:")
        command = [sys.executable, "-m", "lugre_jax.cli", "worker", address,
                   "--tls-ca-file", str(ca), "--tls-cert", str(worker_cert),
                   "--tls-key", str(worker_key), "--", "--name", "tls-worker",
                   "--no-dashboard", "--no-nanny", "--death-timeout", "60",
                   "--local-directory", str(root / "worker")]  # fmt: skip
        procs._spawn("tls-worker", command, {"TMPDIR": str(root)}, dask=False)
        security = Security(tls_ca_file=str(ca), tls_client_cert=str(client[0]),
                            tls_client_key=str(client[1]), require_encryption=True)  # fmt: skip
        with Client(address, timeout=START_TIMEOUT, security=security,
                    set_as_default=False) as admin:  # fmt: skip
            admin.wait_for_workers(1, timeout=START_TIMEOUT)
        yield address, ca, client, root


def test_tls_sweep_matches_in_process(config, reference, tls_cluster, tmp_path):
    from lugre_jax import cli

    address, ca, (cert, key), _ = tls_cluster
    out = tmp_path / "out"
    rc = cli.main(["sweep", str(config.path), "--out", str(out), "--scheduler", address,
                   "--tls-ca-file", str(ca), "--tls-cert", str(cert), "--tls-key", str(key),
                   "--no-plots", "--no-progress"])  # fmt: skip
    assert rc == 0
    assert_same_table(pd.read_parquet(out / "results.parquet"), reference)
    run = json.loads((out / "run.json").read_text())
    # The worker listens where it reaches the scheduler (loopback), over TLS.
    assert [w.rsplit(":", 1)[0] for w in run["executor"]["workers"]] == ["tls://127.0.0.1"]


def test_tls_client_without_the_certificate_is_refused(config, tls_cluster, tmp_path, capsys):
    from lugre_jax import cli

    address, ca, _, root = tls_cluster
    rogue = make_certificates(root, "rogue", ca="rogue-ca")  # another CA's certificate
    base = ["sweep", str(config.path), "--out", str(tmp_path / "out"), "--scheduler", address,
            "--no-progress"]  # fmt: skip
    for extra in ([],  # no certificate at all
                  ["--tls-ca-file", str(ca), "--tls-cert", str(rogue[0]),
                   "--tls-key", str(rogue[1])]):  # fmt: skip
        assert cli.main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and address in err[0], err
    assert not (tmp_path / "out").exists()
    # The scheduler itself refuses them: plain TCP, and TLS with the other CA's certificate.
    with pytest.raises((OSError, TimeoutError)):
        Client(address.replace("tls://", "tcp://"), timeout=5, set_as_default=False)
    security = Security(tls_ca_file=str(ca), tls_client_cert=str(rogue[0]),
                        tls_client_key=str(rogue[1]), require_encryption=True)  # fmt: skip
    with pytest.raises((OSError, TimeoutError)):
        Client(address, timeout=5, security=security, set_as_default=False)


def test_tls_flags_need_a_tls_scheduler(config, tmp_path, capsys):
    from lugre_jax import cli

    missing = str(tmp_path / "nope.pem")
    assert cli.main(["sweep", str(config.path), "--out", str(tmp_path / "out"), "--scheduler",
                     "tls://127.0.0.1:1", "--tls-ca-file", missing]) == 2  # fmt: skip
    assert f"--tls-ca-file {missing}: no such file" in capsys.readouterr().err
    cert = tmp_path / "c.pem"
    cert.write_text("")
    assert cli.main(["sweep", str(config.path), "--out", str(tmp_path / "out"), "--scheduler",
                     "tcp://127.0.0.1:1", "--tls-cert", str(cert)]) == 2  # fmt: skip
    assert "need a tls://HOST:PORT scheduler" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_worker_listens_where_it_reaches_the_scheduler():
    from lugre_jax.execution.dask_local import interface_toward, parse_scheduler

    assert interface_toward("tls://127.0.0.1:8786") == "127.0.0.1"
    assert interface_toward("tcp://localhost:8786") in ("127.0.0.1", "::1")
    assert interface_toward("local:2") is None
    assert parse_scheduler("tls://10.0.0.1:8786") == ("tls", "tls://10.0.0.1:8786")


def test_tls_from_dask_config(config, reference, tls_cluster, tmp_path):
    """No flags: Dask's own `distributed.comm.tls` config (a file or DASK_* variables)."""
    import dask

    from lugre_jax import cli

    address, ca, (cert, key), _ = tls_cluster
    settings = {"distributed.comm.require-encryption": True,
                "distributed.comm.tls.ca-file": str(ca),
                "distributed.comm.tls.client.cert": str(cert),
                "distributed.comm.tls.client.key": str(key)}  # fmt: skip
    with dask.config.set(settings):
        rc = cli.main(["sweep", str(config.path), "--out", str(tmp_path / "out"),
                       "--scheduler", address, "--no-plots", "--no-progress"])  # fmt: skip
    assert rc == 0
    assert_same_table(pd.read_parquet(tmp_path / "out" / "results.parquet"), reference)


@pytest.mark.parametrize("argv, own, dask", [
    (["--", "--name", "w"], [], ["--host", "127.0.0.1", "--name", "w"]),
    (["--nworkers", "2", "--tls-cert", "c.pem", "--", "--name", "w"],
     ["--tls-cert", "c.pem"], ["--host", "127.0.0.1", "--name", "w"]),
    (["--", "--host", "0.0.0.0"], [], ["--host", "0.0.0.0"]),  # told where: as told
])  # fmt: skip
def test_worker_command_line(monkeypatch, argv, own, dask):
    """`lugre-jax worker ADDRESS [own options] [-- dask worker options]`: its own options
    after ADDRESS too, and a listening address on the interface toward the scheduler
    unless one is given."""
    from lugre_jax import cli

    ran = []
    monkeypatch.setattr(os, "execve", lambda exe, command, env: ran.append(command))
    cli.main(["worker", "tls://127.0.0.1:8786", *argv])
    nworkers = "2" if "--nworkers" in argv else "1"
    assert ran[0][3:] == ["tls://127.0.0.1:8786", "--nthreads", "1", "--nworkers", nworkers,
                          "--preload", "lugre_jax.execution.dask_preload", *own, *dask]  # fmt: skip
