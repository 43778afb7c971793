"""The report's per-instance view of a problem without a planar scene (issue 41): its states
and controls against time, not x against its index (a zig-zag)."""

from __future__ import annotations

import numpy as np

from bench.reporting import instance_view
from bench.reporting.report import run_report
from tests.conftest import finished_run


def test_an_instance_of_a_problem_without_a_scene_is_drawn_against_time(tmp_path, monkeypatch):
    run = finished_run(tmp_path, "r", "--problem", "cartpole", "--set", "horizon=8",
                       "--problems", "1", "--per-problem", "2", "--generator", "uniform",
                       "--refiner", "ipopt", "--workers", "1", "--no-plots")
    report = run_report(run)
    assert report.problem.scene(report.problem.sample_params(np.random.default_rng(0), 1)[0]) \
        is None
    drawn = []
    monkeypatch.setattr(instance_view, "save_figure", lambda fig, path: drawn.append(fig) or path)
    (chosen,) = instance_view.instances(report)
    instance_view.plot_instance(report, chosen, tmp_path / "one.png")
    (fig,) = drawn
    problem = report.problem
    labels = problem.state_labels() + problem.control_labels()
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_ylabel() for ax in axes] == labels  # one generator: one column
    assert axes[-1].get_xlabel() == problem.time_label()
    assert all("index" not in ax.get_xlabel() for ax in axes)
    final_time = problem.settings.final_time
    states = axes[0].get_lines()
    assert len(states) >= 2 + 1  # two samples, and at least one refinement
    for line in states:  # the nodes 0..N over [0, T]
        times = line.get_xdata()
        assert len(times) == problem.horizon + 1
        assert times[0] == 0.0 and np.isclose(times[-1], final_time)
