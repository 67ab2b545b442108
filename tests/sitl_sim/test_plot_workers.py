"""The plots drawn by `PlotWorkers` are the inline plots, byte for byte, and a worker's
error reaches the caller."""

from __future__ import annotations

import pytest

from protocol.buildings import load_city
from protocol.scenario import load_scenario
from sitl_sim.harness.fast_mission import run_fast
from sitl_sim.harness.mission import write_outputs
from sitl_sim.harness.plot_workers import PlotWorkers
from sitl_sim.scenarios import DEFAULT_SCENARIO


@pytest.fixture(scope="module")
def mission():
    scenario = load_scenario(DEFAULT_SCENARIO)
    city = load_city(scenario)
    return run_fast(scenario, 3.0, seed=2, planner="ga", city=city), city


def test_the_workers_draw_the_inline_plots_byte_for_byte(mission, tmp_path, caplog):
    result, city = mission
    inline, pooled = tmp_path / "inline", tmp_path / "pooled"
    write_outputs(result, inline, city)
    with PlotWorkers() as workers:
        write_outputs(result, pooled, city, plotter=workers)
        again = workers.draw(result, city, tmp_path)  # the workers take a second job
    for name in ("map.png", "metrics.png", "summary.json", "timeseries.csv"):
        assert (pooled / name).read_bytes() == (inline / name).read_bytes(), name
    assert [p.name for p in again] == ["map.png", "metrics.png"]
    assert (tmp_path / "map.png").read_bytes() == (inline / "map.png").read_bytes()
    assert "plot worker gone" not in caplog.text  # drawn by the worker, not inline


def test_a_workers_error_is_raised_by_draw(mission, tmp_path):
    result, city = mission
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with PlotWorkers() as workers:
        with pytest.raises(OSError):
            workers.draw(result, city, blocker)  # nothing can be written under a file
        assert [p.name for p in workers.draw(result, city, tmp_path)] == ["map.png",
                                                                        "metrics.png"]


def test_figures_whose_worker_is_gone_are_drawn_inline(mission, tmp_path, caplog):
    result, city = mission
    inline = tmp_path / "inline"
    write_outputs(result, inline, city)
    with PlotWorkers() as workers:
        workers._proc.kill()
        workers._proc.join()
        paths = workers.draw(result, city, tmp_path)
    assert [p.name for p in paths] == ["map.png", "metrics.png"]
    for name in ("map.png", "metrics.png"):
        assert (tmp_path / name).read_bytes() == (inline / name).read_bytes(), name
    assert "plot worker gone: map.png, metrics.png drawn inline" in caplog.text


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_a_spawned_or_forked_worker_draws_the_inline_plots(mission, tmp_path, start_method,
                                                          caplog):
    # Either way the worker draws its second figure in a fork of itself.
    result, city = mission
    inline = tmp_path / "inline"
    write_outputs(result, inline, city)
    with PlotWorkers(start_method) as workers:
        paths = workers.draw(result, city, tmp_path)
    assert [p.name for p in paths] == ["map.png", "metrics.png"]
    for name in ("map.png", "metrics.png"):
        assert (tmp_path / name).read_bytes() == (inline / name).read_bytes(), name
    assert "plot worker gone" not in caplog.text


def test_without_worker_processes_the_caller_draws_inline(monkeypatch, caplog):
    import multiprocessing

    from sitl_sim.harness import plot_workers

    def no_processes(method):
        raise OSError("no semaphores here")

    monkeypatch.setattr(multiprocessing, "get_context", no_processes)
    assert plot_workers.start_plot_workers() is None
    assert "plot workers unavailable (no semaphores here)" in caplog.text


def test_where_it_cannot_fork_the_worker_draws_one_figure_after_the_other(
        mission, tmp_path, monkeypatch):
    import multiprocessing

    from sitl_sim.harness import plot_workers, worker_start
    from sitl_sim.harness.plots import figure_jobs

    result, city = mission
    inline = tmp_path / "inline"
    write_outputs(result, inline, city)
    monkeypatch.setattr(worker_start, "context",
                        lambda method=None: multiprocessing.get_context("spawn"))
    replies = plot_workers._draw_all(tuple(figure_jobs(result, city, tmp_path)))
    assert [(kind, path.name) for kind, path in replies] == [("ok", "map.png"),
                                                             ("ok", "metrics.png")]
    for name in ("map.png", "metrics.png"):
        assert (tmp_path / name).read_bytes() == (inline / name).read_bytes(), name
