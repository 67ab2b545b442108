"""The fast-time plan pools: futures completed only at settle, in submission order; worker
processes that solve as inline and hand the generator back."""

import threading
import time

import numpy as np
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


# -- worker processes ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def jobs():
    """Three real plan jobs of the default scenario's UAVs after a few periods, with
    their generators (a copy of each, to solve inline)."""
    import copy

    from companion.core import PlanJob
    from protocol.scenario import load_scenario
    from sitl_sim.harness.fast_time import FastWorld
    from sitl_sim.scenarios import DEFAULT_SCENARIO

    scenario = load_scenario(DEFAULT_SCENARIO)
    world = FastWorld(scenario, seed=2)
    for _ in range(5):
        world.step()
    now = world.epoch_s + world.t_s
    out = []
    for uav in world.uavs:
        request = uav.core.prepare_plan(now + world.period_s, now)
        assert request is not None
        out.append((PlanJob(request, copy.deepcopy(uav.core.rng), None, lambda: now),
                    world.obstruction))
    return out, scenario


def _same_outcome(a, b):
    assert a.beta == b.beta
    ra, rb = a.result, b.result
    assert (ra.command_rad_s, ra.cost, ra.evaluations, ra.safety) == \
        (rb.command_rad_s, rb.cost, rb.evaluations, rb.safety)
    np.testing.assert_array_equal(ra.commands_rad_s, rb.commands_rad_s)
    np.testing.assert_array_equal(ra.positions_m, rb.positions_m)


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_worker_processes_solve_as_inline_and_hand_the_generator_back(jobs, start_method):
    # The workers' obstruction model: inherited by a fork, a copy in a spawned process.
    import copy

    from sitl_sim.harness.plan_pool import ProcessRunner

    jobs, scenario = jobs
    obstruction = jobs[0][1]
    runner = ProcessRunner(2, scenario, "ga", obstruction, start_method=start_method)
    inline = []
    for job, _ in jobs:
        twin = copy.deepcopy(job.rng)
        inline.append((type(job)(job.request, twin, None, job.clock)(), twin))
    futs = [runner.submit(job) for job, _ in jobs]
    assert not any(f.done() for f in futs)
    walls = runner.settle()
    assert len(walls) == 3 and all(w > 0 for w in walls)
    for (job, _), fut, (want, twin) in zip(jobs, futs, inline, strict=True):
        _same_outcome(fut.result(), want)
        # The generator is where solving inline left it: the next plan draws the same.
        assert job.rng.bit_generator.state == twin.bit_generator.state
    runner.shutdown()
    assert all(not p.is_alive() for p in runner._procs)


def test_a_worker_gone_is_replaced_by_solving_inline(jobs, caplog):
    import copy

    from sitl_sim.harness.plan_pool import ProcessRunner

    jobs, scenario = jobs
    job = jobs[1][0]
    job = type(job)(job.request, copy.deepcopy(job.rng), None, job.clock)
    twin = type(job)(job.request, copy.deepcopy(job.rng), None, job.clock)
    runner = ProcessRunner(1, scenario, "ga", jobs[1][1])
    runner._procs[0].kill()
    runner._procs[0].join()
    fut = runner.submit(job)
    with caplog.at_level("WARNING"):
        runner.settle()
    assert "plan worker gone" in caplog.text
    _same_outcome(fut.result(), twin())
    assert job.rng.bit_generator.state == twin.rng.bit_generator.state
    runner.shutdown()


def test_worker_processes_refuse_what_they_cannot_solve(jobs):
    from sitl_sim.harness.plan_pool import ProcessRunner

    jobs, scenario = jobs
    for workers in (0, -1, 1.0, True):
        with pytest.raises(ValueError, match="workers"):
            ProcessRunner(workers, scenario, "ga", None)
    runner = ProcessRunner(1, scenario, "ga", None)
    with pytest.raises(TypeError, match="PlanJob"):
        runner.submit(lambda: 1)
    job = jobs[2][0]
    with pytest.raises(ValueError, match="frozen time"):
        runner.submit(type(job)(job.request, job.rng, 0.3, job.clock))
    runner.shutdown()


def test_plans_not_reached_by_an_early_stop_stay_for_the_next_settle(jobs):
    # Collecting one plan at a time and stopping early must not lose the rest: their
    # answers are still in the pipe, in order.
    import copy

    from sitl_sim.harness.plan_pool import ProcessRunner

    jobs, scenario = jobs
    runner = ProcessRunner(1, scenario, "ga", jobs[0][1], start_method="fork")
    inline = []
    for job, _ in jobs:
        twin = copy.deepcopy(job.rng)
        inline.append(type(job)(job.request, twin, None, job.clock)())
    futs = [runner.submit(job) for job, _ in jobs]
    first = next(runner.settled())
    assert first > 0 and futs[0].done() and not futs[1].done()
    assert len(runner.settle()) == 2
    for fut, want in zip(futs, inline, strict=True):
        _same_outcome(fut.result(), want)
    runner.shutdown()
