"""`relay-sim experiment --executor local|dask [--scheduler ADDRESS]`: the same CSVs either way.

One small experiment (with-without at the reduced size: two 5 s missions) runs as a user
runs it, `relay-sim experiment` in its own process: on today's local process pool, on a
Dask LocalCluster of two workers, and on an existing cluster (a `dask scheduler` and a
`dask worker` process on free ports). series.csv must be identical byte for byte; so
must runs.csv, less its three wall-clock columns (the step and mission times that the
search experiments report are measured, and differ between any two runs). A bad
--scheduler is one error line naming it, exit 2.
"""

from __future__ import annotations

import csv
import io
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_sim.harness.executors import completions
from tests.processes import ROOT, free_port

TIMING_COLUMNS = ("step_ms_median", "step_ms_p95", "wall_s")
EXPERIMENT = "with-without"


def _relay_sim(*args: str, timeout_s: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sitl_sim.harness.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout_s)


def _experiment(out: Path, *extra: str) -> Path:
    res = _relay_sim("experiment", EXPERIMENT, "--reduced", "--jobs", "2", "--no-progress",
                     "--out", str(out), *extra)
    assert res.returncode == 0, res.stderr
    return out / EXPERIMENT


def _without_timing(path: Path) -> str:
    rows = list(csv.reader(path.open(newline="", encoding="utf-8")))
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMING_COLUMNS]
    assert len(keep) == len(rows[0]) - len(TIMING_COLUMNS), rows[0]
    buf = io.StringIO()
    csv.writer(buf).writerows([[row[i] for i in keep] for row in rows])
    return buf.getvalue()


def _same_results(a: Path, b: Path) -> None:
    assert (a / "series.csv").read_bytes() == (b / "series.csv").read_bytes()
    assert len((a / "runs.csv").read_text().splitlines()) == 3  # header + two missions
    assert _without_timing(a / "runs.csv") == _without_timing(b / "runs.csv")


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    return _experiment(tmp_path_factory.mktemp("local"))


def test_a_local_cluster_gives_the_local_pool_csvs(local_run, tmp_path):
    _same_results(local_run, _experiment(tmp_path, "--executor", "dask"))


def _wait_for_port(port: int, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the dask scheduler exited"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"no dask scheduler on port {port} after {timeout_s:g} s")


def test_an_existing_cluster_gives_the_local_pool_csvs(local_run, tmp_path):
    """`dask scheduler` and `dask worker` as a user starts them on other machines."""
    port = free_port(socket.SOCK_STREAM)
    address = f"tcp://127.0.0.1:{port}"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    procs = []
    try:
        with open(tmp_path / "scheduler.log", "wb") as log:
            procs.append(subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", str(port),
                                           "--dashboard-address", ":0"], cwd=ROOT, env=env,
                                          stdout=log, stderr=subprocess.STDOUT))
        _wait_for_port(port, procs[0])
        with open(tmp_path / "worker.log", "wb") as log:
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers",
                 "2", "--nthreads", "1", "--dashboard-address", ":0"], cwd=ROOT, env=env,
                stdout=log, stderr=subprocess.STDOUT))
        _same_results(local_run, _experiment(tmp_path / "out", "--executor", "dask",
                                             "--scheduler", address))
    finally:
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.mark.parametrize("address, says", [
    ("tcp://127.0.0.1:{closed}", "no Dask scheduler at"),
    ("nonsense://somewhere", "bad address"),
    ("tcp://127.0.0.1", "missing port"),
    ("tcp://no-such-host.invalid:8786", "cannot resolve"),
])
def test_a_bad_scheduler_is_one_line_and_exit_2(tmp_path, address, says):
    address = address.format(closed=free_port(socket.SOCK_STREAM))
    res = _relay_sim("experiment", EXPERIMENT, "--reduced", "--executor", "dask",
                     "--scheduler", address, "--out", str(tmp_path), timeout_s=60.0)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("relay-sim experiment: error: --scheduler: ")
    assert says in lines[0]
    assert not (tmp_path / EXPERIMENT).exists()  # nothing ran


def test_scheduler_needs_the_dask_executor(tmp_path):
    res = _relay_sim("experiment", EXPERIMENT, "--scheduler", "tcp://127.0.0.1:8786",
                     "--out", str(tmp_path), timeout_s=60.0)
    assert res.returncode == 2
    assert res.stderr.strip() == "relay-sim experiment: error: --scheduler: needs --executor dask"


def _square(x: int) -> int:
    return x * x


@pytest.mark.parametrize("executor, jobs", [("local", 1), ("local", 2), ("dask", 2)])
def test_completions_yield_every_index_once(executor, jobs):
    got = dict(completions(_square, list(range(7)), executor=executor, jobs=jobs))
    assert got == {i: i * i for i in range(7)}


def _worker_pid(x: int) -> tuple[int, int]:
    time.sleep(0.05)  # both workers take a share
    return x, os.getpid()


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("run 3 failed")
    return x


def test_a_kept_pool_serves_every_call_with_the_same_workers():
    from sitl_sim.harness.executors import LocalPool

    with LocalPool(2) as pool:
        first = dict(completions(_worker_pid, list(range(6)), jobs=2, pool=pool))
        with pytest.raises(ValueError, match="run 3 failed"):
            dict(completions(_fail_on_three, list(range(6)), jobs=2, pool=pool))
        second = dict(completions(_worker_pid, list(range(6)), jobs=2, pool=pool))
        assert sorted(first) == sorted(second) == list(range(6))
        pids = {pid for _, pid in first.values()}
        assert pids == {pid for _, pid in second.values()}  # an error stops no worker
        assert os.getpid() not in pids and len(pids) <= 2
    assert pool._pool is None
