"""The fast-time plan pool: futures completed only at settle, in submission order."""

import threading
import time

import pytest

from sitl_sim.harness.plan_pool import PooledRunner


def test_futures_wait_for_settle_and_keep_their_order():
    runner = PooledRunner(2)
    names = []
    futs = [runner.submit(lambda k=k: (time.sleep(0.02 * (3 - k)), names.append(k), k)[2])
            for k in range(3)]
    time.sleep(0.2)  # every job has finished on the pool
    assert sorted(names) == [0, 1, 2]
    assert not any(f.done() for f in futs)  # nothing is collected before settle
    walls = runner.settle()
    assert [f.result() for f in futs] == [0, 1, 2]
    assert len(walls) == 3 and all(w > 0 for w in walls)
    assert runner.settle() == []
    runner.shutdown()


def test_plans_run_on_the_pool_threads():
    runner = PooledRunner(2)
    fut = runner.submit(lambda: threading.current_thread().name)
    runner.settle()
    assert fut.result().startswith("plan")
    runner.shutdown()


def test_an_error_reaches_its_future_only():
    runner = PooledRunner(2)
    bad = runner.submit(lambda: 1 / 0)
    good = runner.submit(lambda: 7)
    walls = runner.settle()
    with pytest.raises(ZeroDivisionError):
        bad.result()
    assert good.result() == 7
    assert walls[0] != walls[0] and walls[1] > 0  # NaN for the failed plan
    runner.shutdown()


@pytest.mark.parametrize("threads", [0, 1, -2, 2.0, True, "2"])
def test_bad_thread_counts(threads):
    with pytest.raises(ValueError, match="threads"):
        PooledRunner(threads)
