"""How fast time's helper processes start: forked only from a single-threaded caller, and
ended by their caller's end even when it is killed outright."""

import select
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from sitl_sim.harness.worker_start import context


def _python(code: str, timeout_s: float = 60.0) -> str:
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, timeout=timeout_s, check=True)
    return done.stdout


def test_it_forks_a_single_threaded_caller_and_spawns_from_a_threaded_one():
    out = _python("""
        import threading
        from sitl_sim.harness.worker_start import context

        alone = context().get_start_method()
        stop = threading.Event()
        threading.Thread(target=stop.wait).start()
        crowded = context().get_start_method()
        stop.set()
        print(alone, crowded)
    """)
    assert out.split() == ["fork", "spawn"]


def test_a_named_start_method_is_used_and_a_bad_one_named():
    assert context("spawn").get_start_method() == "spawn"
    with pytest.raises(ValueError, match="method: expected one of"):
        context("forkserver!")


def _pid_gone(pid: int, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True  # dead, not yet reaped by whoever adopted it
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False


_CALLER = """
import sys, time
from sitl_sim.harness.worker_start import context, receive


def serve(conn):
    from sitl_sim.harness.worker_start import child_setup

    child_setup()
    while (msg := receive(conn)) is not None:
        conn.send(msg * 2)


if __name__ == "__main__":
    ctx = context(sys.argv[1])
    ours, theirs = ctx.Pipe()
    helper = ctx.Process(target=serve, args=(theirs,), daemon=True)
    helper.start()
    ours.send(21)
    print(helper.pid, ours.recv(), flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_a_helper_ends_when_its_caller_is_killed(method, tmp_path):
    # A forked helper holds a copy of the caller's end of its pipe, so it sees no end of
    # file when the caller dies; it must end on the caller's sentinel instead.
    script = tmp_path / "caller.py"
    script.write_text(_CALLER)
    proc = subprocess.Popen([sys.executable, str(script), method], stdout=subprocess.PIPE,
                            text=True)
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        assert ready, "the caller did not report its helper"
        pid, answer = proc.stdout.readline().split()
        assert answer == "42"
        proc.send_signal(signal.SIGKILL)  # no atexit, no terminate of daemonic children
        proc.wait(timeout=10)
        assert _pid_gone(int(pid), within_s=10.0), "the helper outlived its caller"
    finally:
        proc.kill()
        proc.wait()


def _echo(conn):
    from sitl_sim.harness.worker_start import child_setup, receive

    child_setup()
    while (msg := receive(conn)) is not None:
        conn.send(msg * 2)


def test_terminate_ends_a_forked_helper_whatever_its_caller_does_with_sigterm():
    # A daemon's graceful SIGTERM handler, inherited by a fork, must not keep it alive.
    old = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        ctx = context("fork")
        ours, theirs = ctx.Pipe()
        helper = ctx.Process(target=_echo, args=(theirs,), daemon=True)
        helper.start()
    finally:
        signal.signal(signal.SIGTERM, old)
    ours.send(2)
    assert ours.recv() == 4  # set up and serving
    helper.terminate()
    helper.join(timeout=10)
    assert helper.exitcode == -signal.SIGTERM
