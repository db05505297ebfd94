"""The Foxglove layout shipped in configs/foxglove-layout.json (built here with foxglove-sdk's
layout types, so its topic names are the recorder's): the camera with the tracked and goal
points, the 3-D frame tree, and plots of the feature error, the command and the timing.

Regenerate: ``python -m vsd.record.layout > configs/foxglove-layout.json``.
"""

from __future__ import annotations

import json

from vsd.record import schema as sc


def build_layout():
    import foxglove.layouts as fl

    camera = fl.ImagePanel(title="camera: tracked (green) and goal (red) points", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(
            image_topic=sc.TOPIC_IMAGE, calibration_topic=sc.TOPIC_CALIBRATION,
            annotations={sc.TOPIC_ANNOTATIONS: fl.ImageAnnotationSettings(visible=True)})))
    scene = fl.ThreeDeePanel(title="frames: base, tool, camera, target, goal camera",
                             config=fl.ThreeDeeConfig(follow_tf=sc.FRAME_BASE))

    def plot(title: str, series: list[tuple[str, str]]):
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=path, label=label, enabled=True) for path, label in series],
            show_legend=True))

    error = plot("feature error (px)", [(f"{sc.TOPIC_STATE}.feature_error_px", "max point error")])
    command = plot("command (m/s, rad/s or rad/s per joint)",
                   [(f"{sc.TOPIC_COMMAND}.values[{i}]", f"cmd[{i}]") for i in range(6)])
    timing = plot("control loop timing (us)", [(f"{sc.TOPIC_TIMING}.lateness_us", "lateness"),
                                               (f"{sc.TOPIC_TIMING}.compute_us", "compute")])
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=error), fl.SplitItem(proportion=1, content=command),
        fl.SplitItem(proportion=1, content=timing)])
    left = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=camera), fl.SplitItem(proportion=2, content=scene)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=left), fl.SplitItem(proportion=2, content=right)]))


def layout_json() -> str:
    """The layout as indented JSON text (what configs/foxglove-layout.json holds)."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
