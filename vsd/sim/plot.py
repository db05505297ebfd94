"""The panels of a run: camera trajectory in 3-D, feature trajectories in the image, feature
error and the camera velocity command versus time [s]; with ``vsd sim --render`` a row of the
rendered frames with the tracked and goal features under them; and the side-by-side
comparison of several laws.

Matplotlib with the Agg backend (no display needed).  Long excursions (a camera retreating
to infinity, points behind the camera) are cut at a box around the scene; the panel title
says what happened.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from vsd.sim.closed_loop import SimResult

_OUTCOME = {
    "converged": "converged",
    "stalled": "stalled",
    "crossed-target-plane": "through the target plane",
    "diverged": "diverged",
    "max-iterations": "no convergence",
    "law-error": "law error",
    "target-lost": "target lost",
}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def outcome_text(r: SimResult) -> str:
    """A short line: what the run did."""
    text = f"{_OUTCOME.get(r.stop_reason, r.stop_reason)}, {r.iterations} it"
    if r.stop_reason == "stalled" and r.rank:
        text += f", rank {r.rank[-1]}"
    if r.stop_reason == "diverged" and r.max_camera_distance_m > 0:
        text += f", {r.max_camera_distance_m:.3g} m away"
    return text


def _scene_box(r: SimResult) -> tuple[np.ndarray, np.ndarray]:
    pts = np.array(r.points_w)
    start = np.array(r.camera_positions[0])
    goal = np.array(r.w_T_cd)[:3, 3]
    P = np.array(r.camera_positions)
    centroid = pts.mean(axis=0)
    reach = 3.0 * float(np.linalg.norm(start - centroid))
    near = P[np.linalg.norm(P - centroid, axis=1) < reach]  # show excursions, not escapes
    allp = np.vstack([pts, start, goal, near])
    centre = 0.5 * (allp.min(axis=0) + allp.max(axis=0))
    half = 0.5 * float((allp.max(axis=0) - allp.min(axis=0)).max()) * 1.5 + 0.1
    return centre - half, centre + half


def _clip_path(P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Positions outside the box become NaN (matplotlib 3-D does not clip)."""
    P = P.copy()
    P[np.any((P < lo) | (P > hi), axis=1)] = np.nan
    return P


def _draw_camera(ax, w_R_c: np.ndarray, p: np.ndarray, size: float, color: str) -> None:
    """A small pyramid: the camera centre and its viewing direction (z)."""
    corners = np.array([[-1, -0.75, 1.5], [1, -0.75, 1.5], [1, 0.75, 1.5], [-1, 0.75, 1.5]]) * size
    cw = corners @ w_R_c.T + p
    for c in cw:
        ax.plot(*zip(p, c), color=color, lw=0.8)
    loop = np.vstack([cw, cw[:1]])
    ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=color, lw=0.8)


def draw_panels(axes, r: SimResult, title: str | None = None, colors=None) -> None:
    """Fill the axes (3-D, image, error[, velocity]) with one run; the velocity panel adds a
    twin axis on its right for the angular part."""
    ax3d, axim, axerr = axes[:3]
    axvel = axes[3] if len(axes) > 3 else None
    lo, hi = _scene_box(r)
    size = 0.06 * float((hi - lo).max())
    # 3-D: target, camera path, start and goal cameras
    pts = np.array(r.points_w)
    loop = np.vstack([pts, pts[:1]])
    ax3d.plot(loop[:, 0], loop[:, 1], loop[:, 2], "k-", lw=1.5)
    ax3d.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c="k", s=8)
    P = np.array(r.camera_positions)
    Pc = _clip_path(P, lo, hi)
    ax3d.plot(Pc[:, 0], Pc[:, 1], Pc[:, 2], "b-", lw=1.2)
    _draw_camera(ax3d, np.array(r.camera_axes[0]), P[0], size, "tab:red")
    wd = np.array(r.w_T_cd)
    _draw_camera(ax3d, wd[:3, :3], wd[:3, 3], size, "tab:green")
    if np.all(np.isfinite(Pc[-1])):
        _draw_camera(ax3d, np.array(r.camera_axes[-1]), P[-1], size * 0.7, "tab:blue")
    ax3d.set_xlim(lo[0], hi[0])
    ax3d.set_ylim(lo[1], hi[1])
    ax3d.set_zlim(lo[2], hi[2])
    ax3d.set_xlabel("x [m]", fontsize=7)
    ax3d.set_ylabel("y [m]", fontsize=7)
    ax3d.set_zlabel("z [m]", fontsize=7)
    ax3d.tick_params(labelsize=6)
    # image: point trajectories
    w, h = r.width, r.height
    axim.add_patch(_rect(w, h))
    traj = [np.array(f) for f in r.image_points if len(f)]
    if traj:
        T = np.stack(traj)  # (k, N, 2)
        for i in range(T.shape[1]):
            c = None if colors is None else colors[i % len(colors)]
            axim.plot(T[:, i, 0], T[:, i, 1], "-", lw=1.0, color=c)
            axim.plot(T[0, i, 0], T[0, i, 1], "o", ms=3, color="tab:red")
    D = np.array(r.desired_uv)
    axim.plot(D[:, 0], D[:, 1], "x", ms=5, color="tab:green", mew=1.5)
    axim.set_xlim(-0.5 * w, 1.5 * w)
    axim.set_ylim(1.5 * h, -0.5 * h)  # image y down
    axim.set_aspect("equal")
    axim.set_xlabel("u [px]", fontsize=7)
    axim.set_ylabel("v [px]", fontsize=7)
    axim.tick_params(labelsize=6)
    # error versus time: sample k is the state after k commands of dt each
    err = np.array([e if e is not None and math.isfinite(e) else np.nan for e in r.feature_error_px])
    t_s = np.arange(err.size) * r.dt
    axerr.semilogy(t_s, np.maximum(err, 1e-3), "b-" if err.size > 3 else "bo-", lw=1.2, ms=4)
    if r.stop_reason == "stalled" and err.size:
        # nothing changes after a zero command: show the error held over the budget
        t_end = max(r.max_iterations, err.size) * r.dt
        axerr.plot([t_s[-1], t_end], [err[-1], err[-1]], "b:", lw=1.2)
        axerr.text(0.5, 0.5, f"stalled (rank {r.rank[-1] if r.rank else '?'})", color="b",
                   transform=axerr.transAxes, ha="center", fontsize=8)
    axerr.axhline(1.0, color="0.5", lw=0.8, ls="--")
    axerr.set_xlabel("time [s]", fontsize=7)
    axerr.set_ylabel("max feature error [px]", fontsize=7)
    axerr.tick_params(labelsize=6)
    axerr.grid(True, which="both", lw=0.3)
    if axvel is not None:
        draw_velocity(axvel, r)
    ax3d.set_title(title if title is not None else f"{r.law}: {outcome_text(r)}", fontsize=9)


LINEAR_COLORS = ("tab:red", "tab:green", "tab:blue")


def draw_velocity(ax, r: SimResult):
    """The camera twist command (camera frame) versus time: v_x, v_y, v_z [m/s] solid on
    ``ax``, w_x, w_y, w_z [rad/s] dashed on a twin axis (returned).  A command is held for dt,
    so it is drawn as steps from k dt to (k+1) dt."""
    V = np.array(r.command, dtype=float).reshape(-1, 6)
    t_s = np.arange(V.shape[0] + 1) * r.dt
    axw = ax.twinx()
    handles = []
    for i, (c, name) in enumerate(zip(LINEAR_COLORS, "xyz")):
        if V.shape[0]:
            handles.append(ax.stairs(V[:, i], t_s, color=c, lw=1.1, label=f"v{name}"))
    for i, (c, name) in enumerate(zip(LINEAR_COLORS, "xyz")):
        if V.shape[0]:
            handles.append(axw.stairs(V[:, 3 + i], t_s, color=c, lw=1.1, ls="--", label=f"w{name}"))
    # symmetric limits: both zero lines on the same height
    for a, part in ((ax, V[:, :3]), (axw, V[:, 3:])):
        top = float(np.nanmax(np.abs(part[np.isfinite(part)]), initial=0.0)) * 1.1 or 1.0
        a.set_ylim(-top, top)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("time [s]", fontsize=7)
    ax.set_ylabel("camera linear velocity v [m/s] (solid)", fontsize=7)
    axw.set_ylabel("camera angular velocity w [rad/s] (dashed)", fontsize=7)
    ax.tick_params(labelsize=6)
    axw.tick_params(labelsize=6)
    ax.grid(True, lw=0.3)
    if handles:
        ax.legend(handles=handles, fontsize=6, loc="upper right", ncol=2, handlelength=1.6)
    return axw


def draw_frame(ax, frame, r: SimResult) -> None:
    """One rendered frame (grey image) with the tracked features (red circles) and the goal
    features (green crosses); the title says the iteration and time."""
    ax.imshow(frame.image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    if frame.uv is not None:
        uv = np.asarray(frame.uv, dtype=float)
        ax.plot(uv[:, 0], uv[:, 1], "o", mfc="none", mec="tab:red", ms=7, mew=1.2, label="tracked")
    D = np.array(r.desired_uv)
    ax.plot(D[:, 0], D[:, 1], "x", color="tab:green", ms=7, mew=1.5, label="goal")
    ax.set_xlim(-0.5, r.width - 0.5)
    ax.set_ylim(r.height - 0.5, -0.5)
    status = "" if frame.uv is not None else ", target lost"
    ax.set_title(f"iteration {frame.iteration}, t = {frame.iteration * r.dt:.2f} s{status}", fontsize=8)
    ax.set_xlabel("u [px]", fontsize=7)
    ax.set_ylabel("v [px]", fontsize=7)
    ax.tick_params(labelsize=6)


def _rect(w: int, h: int):
    from matplotlib.patches import Rectangle

    return Rectangle((0, 0), w, h, fill=False, ec="0.3", lw=1.0)


def run_figure(r: SimResult, frames=()):
    """The figure of one run: 3-D, image trajectories, error and camera velocity versus time
    side by side; with ``frames`` (:class:`vsd.sim.render.KeptFrame` list, the rendered
    camera's) a second row showing them with the tracked and goal features."""
    plt = _pyplot()
    frames = list(frames)
    rows = 2 if frames else 1
    fig = plt.figure(figsize=(17, 4.2 * rows))
    grid = fig.add_gridspec(rows, max(4, len(frames)) if frames else 4)
    axes = (fig.add_subplot(grid[0, 0], projection="3d"), fig.add_subplot(grid[0, 1]),
            fig.add_subplot(grid[0, 2]), fig.add_subplot(grid[0, 3]))
    draw_panels(axes, r)
    axes[1].set_title("feature trajectories", fontsize=9)
    axes[2].set_title(f"error (case {r.case}, gain {r.gain:g}, dt {r.dt:g} s)", fontsize=9)
    axes[3].set_title("camera velocity command (camera frame)", fontsize=9)
    for j, f in enumerate(frames):
        draw_frame(fig.add_subplot(grid[1, j]), f, r)
    if frames:
        fig.axes[-1].legend(fontsize=6, loc="lower right")
    fig.tight_layout()
    return fig


def plot_run(r: SimResult, path: str | Path, frames=()) -> None:
    """One run (:func:`run_figure`), saved to ``path`` (PNG, SVG, PDF by suffix)."""
    plt = _pyplot()
    fig = run_figure(r, frames)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def compare_figure(results: list[SimResult], case_name: str):
    """Every run side by side: one column per law, the four panels as rows."""
    plt = _pyplot()
    n = len(results)
    fig = plt.figure(figsize=(2.9 * n + 0.6, 11.4))
    for j, r in enumerate(results):
        axes = (fig.add_subplot(4, n, j + 1, projection="3d"), fig.add_subplot(4, n, n + j + 1),
                fig.add_subplot(4, n, 2 * n + j + 1), fig.add_subplot(4, n, 3 * n + j + 1))
        draw_panels(axes, r, title=f"{r.law}\n{outcome_text(r)}")
    fig.suptitle(f"case {case_name}: camera trajectory (start red, goal green), "
                 f"image trajectories (goal x), max feature error, camera velocity", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    return fig


def plot_compare(results: list[SimResult], path: str | Path, case_name: str) -> None:
    """:func:`compare_figure` saved to ``path``."""
    plt = _pyplot()
    fig = compare_figure(results, case_name)
    fig.savefig(path, dpi=80)
    plt.close(fig)
