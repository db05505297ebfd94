"""The tracking runs' plot: feature error against time for each run (one colour per observer),
and the tool's displacement from its start (mm).  Matplotlib, Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vsd.sim.tracking import TrackingResult


def tracking_figure(results: list[TrackingResult], title: str):
    from vsd.sim.plot import _pyplot

    plt = _pyplot()
    fig, (ax_e, ax_p) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for r in results:
        label = r.observer + (" + LQ" if r.lq else "")
        t = np.asarray(r.t_s)
        ax_e.plot(t, np.asarray(r.error_px), lw=1.0, label=label)
        p = np.asarray(r.tool_m)
        ax_p.plot(t, 1000.0 * np.linalg.norm(p - p[0], axis=1), lw=1.0, label=label)
    ax_e.set_ylabel("feature error [px]" + (" (centroid)" if results and results[0].robot == "ptu" else ""))
    ax_e.set_yscale("symlog", linthresh=1.0)
    ax_e.grid(True, alpha=0.3)
    ax_e.legend(loc="upper right")
    ax_e.set_title(title)
    ax_p.set_ylabel("tool displacement [mm]")
    ax_p.set_xlabel("time [s]")
    ax_p.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def plot_tracking(results: list[TrackingResult], path: str | Path, title: str) -> None:
    fig = tracking_figure(results, title)
    fig.savefig(str(path))
    import matplotlib.pyplot as plt

    plt.close(fig)
