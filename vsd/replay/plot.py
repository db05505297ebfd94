"""Recorded against replayed commands: one panel per command axis versus time [s], and the
difference on a log scale.  Matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

_TWIST = ("vx [m/s]", "vy [m/s]", "vz [m/s]", "wx [rad/s]", "wy [rad/s]", "wz [rad/s]")


def axis_labels(command_space: str, n: int) -> list[str]:
    if command_space == "twist" and n == 6:
        return list(_TWIST)
    return [f"qdot{i} [rad/s]" for i in range(n)]


def replay_figure(res):
    """The figure: n command panels (recorded solid, replayed dashed) + |difference|."""
    from vsd.replay.engine import flat_overrides
    from vsd.sim.plot import _pyplot

    plt = _pyplot()
    t, rec, rep = res.arrays()
    t = t - t[0] if t.size else t
    n = rec.shape[1]
    cols = 2 if n > 3 else 1
    rows = -(-n // cols) + 1
    fig = plt.figure(figsize=(6.5 * cols, 2.2 * rows))
    grid = fig.add_gridspec(rows, cols)
    labels = axis_labels(res.command_space, n)
    for i in range(n):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        ax.plot(t, rec[:, i], "-", color="tab:blue", lw=1.4, label="recorded")
        ax.plot(t, rep[:, i], "--", color="tab:orange", lw=1.2, label="replayed")
        ax.set_ylabel(labels[i], fontsize=8)
        ax.set_xlabel("time since the first cycle [s]", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    axd = fig.add_subplot(grid[rows - 1, :])
    d = np.abs(rep - rec).max(axis=1) if rec.size else np.zeros(0)
    axd.semilogy(t, np.maximum(d, 1e-17), "k-", lw=1.0)
    axd.axhline(1e-9, color="tab:red", lw=0.8, ls="--", label="1e-9")
    axd.set_ylabel("max |replayed - recorded|", fontsize=8)
    axd.set_xlabel("time since the first cycle [s]", fontsize=7)
    axd.tick_params(labelsize=7)
    axd.legend(fontsize=7)
    axd.grid(True, which="both", lw=0.3)
    over = ", ".join(f"{k}={v}" for k, v in flat_overrides(res.overrides)) or "recorded config"
    verdict = ("reproduced" if res.reproduced else
               ("differs" if res.overrides else f"diverged at cycle {res.first_divergence.cycle}"
                if res.first_divergence else "measurement diverged"))
    fig.suptitle(f"{Path(res.path).name}: {over}: law {res.law}, gain {res.gain:g}, "
                 f"measurements {res.measurements} -- {verdict}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    return fig


def plot_replay(res, path: str | Path) -> None:
    from vsd.sim.plot import _pyplot

    plt = _pyplot()
    fig = replay_figure(res)
    fig.savefig(path, dpi=90)
    plt.close(fig)
