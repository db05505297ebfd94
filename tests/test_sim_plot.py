"""`vsd sim` plots: four panels (3-D, image, error and camera velocity versus time [s]); with
`--render` a row of rendered frames with the tracked and goal features."""

import re

import numpy as np
import pytest

from vsd.sim.cases import builtin_case
from vsd.sim.closed_loop import simulate
from vsd.sim.plot import compare_figure, run_figure
from vsd.sim.render import FrameKeeper, KeptFrame, RenderedCamera
from tests.test_sim_cases import run_cli


@pytest.fixture
def plt():
    from vsd.sim.plot import _pyplot

    p = _pyplot()
    yield p
    p.close("all")


def _labels(fig):
    return [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]


def test_run_figure_has_error_and_velocity_versus_time(plt):
    r = simulate(builtin_case("general"), "ibvs", max_iterations=40, dt=0.05)
    fig = run_figure(r)
    # 3-D, image, error, velocity (linear) + its twin (angular)
    assert len(fig.axes) == 5
    ax3d, axim, axerr, axv, axw = fig.axes
    assert ax3d.name == "3d" and axim.get_xlabel() == "u [px]"
    assert axerr.get_xlabel() == "time [s]" and axerr.get_ylabel() == "max feature error [px]"
    assert axv.get_xlabel() == "time [s]"
    assert "[m/s]" in axv.get_ylabel() and "[rad/s]" in axw.get_ylabel()
    # the error is drawn against seconds: its last sample at iterations * dt
    t_err = axerr.lines[0].get_xdata()
    assert t_err[-1] == pytest.approx(r.iterations * r.dt)
    # the velocity panel draws the six command components as steps over [k dt, (k+1) dt)
    V = np.array(r.command)
    lin = [p for p in axv.patches]
    ang = [p for p in axw.patches]
    assert len(lin) == 3 and len(ang) == 3
    for i, patch in enumerate(lin + ang):
        verts = patch.get_path().vertices
        # stairs outline: the values are the y of the horizontal segments
        ys = np.unique(np.round(verts[:, 1], 12))
        assert np.isin(np.round(V[:, i], 12), ys).all()
        assert verts[:, 0].max() == pytest.approx(r.iterations * r.dt)
    # limits symmetric about zero (the linear and angular zero lines coincide)
    lo, hi = axv.get_ylim()
    assert lo == pytest.approx(-hi) and hi >= np.abs(V[:, :3]).max()
    lo, hi = axw.get_ylim()
    assert lo == pytest.approx(-hi) and hi >= np.abs(V[:, 3:]).max()


def test_rendered_frames_are_drawn_with_tracked_and_goal_features(plt):
    case = builtin_case("general")
    cam = RenderedCamera(case)
    r = simulate(case, "ibvs", measurer=cam, max_iterations=25)
    frames = cam.frames.selection(4)
    assert [f.iteration for f in frames][0] == 0 and frames[-1].iteration == r.iterations - 1
    fig = run_figure(r, frames)
    image_axes = [ax for ax in fig.axes if ax.images]
    assert len(image_axes) == len(frames) == 4
    for ax, f in zip(image_axes, frames):
        shown = ax.images[0].get_array()
        assert shown.shape == (case.height, case.width)
        assert np.array_equal(np.asarray(shown), f.image)  # the rendered frame itself
        tracked, goal = ax.lines[0], ax.lines[1]
        assert np.allclose(np.column_stack([tracked.get_xdata(), tracked.get_ydata()]), f.uv)
        assert np.allclose(np.column_stack([goal.get_xdata(), goal.get_ydata()]), case.desired_uv)
        assert ax.get_title().startswith(f"iteration {f.iteration}, t = {f.iteration * r.dt:.2f} s")


def test_compare_figure_has_a_velocity_row(plt):
    case = builtin_case("symmetric")
    runs = [simulate(case, law, max_iterations=30) for law in ("pbvs", "2.5d")]
    fig = compare_figure(runs, case.name)
    # per law: 3-D, image, error, velocity + twin
    assert len(fig.axes) == 5 * len(runs)
    assert sum(ax.get_xlabel() == "time [s]" for ax in fig.axes) == 2 * len(runs)
    assert sum("[rad/s]" in ax.get_ylabel() for ax in fig.axes) == len(runs)


def test_frame_keeper_keeps_a_bounded_even_selection_and_the_newest():
    keeper = FrameKeeper(capacity=8)
    img = np.zeros((2, 2), np.uint8)
    for k in range(101):
        keeper.add(KeptFrame(k, img, None))
    assert len(keeper.kept) <= 8
    its = sorted(keeper.kept)
    assert its[0] == 0 and len(set(np.diff(its))) == 1  # evenly spaced
    sel = [f.iteration for f in keeper.selection(4)]
    assert sel[0] == 0 and sel[-1] == 100 and len(sel) == 4 and sel == sorted(sel)


def test_cli_render_plot_shows_frames_and_time_axes(tmp_path):
    svg = tmp_path / "r.svg"
    assert run_cli(["--law", "ibvs", "--case", "general", "--render", "--max-iterations", "20",
                    "--plot", str(svg)]) == 0
    text = svg.read_text()
    assert text.count("<image") == 4  # the rendered frames
    comments = set(re.findall(r"<!-- (.*?) -->", text))  # matplotlib names each text in a comment
    assert {"time [s]", "tracked", "goal", "camera linear velocity v [m/s] (solid)",
            "camera angular velocity w [rad/s] (dashed)"} <= comments
    assert "iteration 0, t = 0.00 s" in comments


def test_cli_plot_without_render_draws_no_frame(tmp_path):
    svg = tmp_path / "p.svg"
    assert run_cli(["--law", "pbvs", "--case", "general", "--max-iterations", "20",
                    "--plot", str(svg)]) == 0
    text = svg.read_text()
    assert "<image" not in text and "<!-- time [s] -->" in text
