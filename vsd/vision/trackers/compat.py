"""Which tracker finds which target: the one table the config check uses.

``target.kind`` describes the printed target (and is what the simulated camera draws);
``vision.tracker`` must be able to find it, or the daemon would sit in ``target_lost`` forever.
The table was measured by rendering each simulated target kind at the default start and goal
views and running every tracker on the frames; tests/test_tracker_target_compat.py re-measures
it both ways (every "finds" is found within 2 px, every other pair is never found) so the table
cannot drift from the trackers.

* "dots" finds only the dot pattern (blobs).
* "esm", "lk", "klt" acquire their template (the target's texture) with ORB features +
  RANSAC: the textured target and the ArUco marker have corners to match; the four symmetric
  dots do not.  With ``template = "first-frame"`` and ``roi_px`` they start from the given
  image region instead and then track the dots too, but cannot re-acquire them after a loss.
* "aruco" and "apriltag" are one detector with different default dictionaries: they find an
  "aruco" target only when the tracker's dictionary and marker id are the target's
  (``target.dictionary``, ``target.marker_id``).
"""

from __future__ import annotations

#: tracker -> the target kinds it acquires from scratch.
FINDS: dict[str, frozenset[str]] = {
    "dots": frozenset({"dots"}),
    "esm": frozenset({"texture", "aruco"}),
    "lk": frozenset({"texture", "aruco"}),
    "klt": frozenset({"texture", "aruco"}),
    "aruco": frozenset({"aruco"}),
    "apriltag": frozenset({"aruco"}),
}

#: trackers that can start from ``template = "first-frame"`` + ``roi_px`` on any kind.
FIRST_FRAME_TRACKERS = frozenset({"esm", "lk", "klt"})

#: trackers that read a marker dictionary (``vision.options.dictionary``).
MARKER_TRACKERS = frozenset({"aruco", "apriltag"})


def dictionary_name(name: str) -> str:
    """Canonical spelling of an OpenCV marker dictionary name ("apriltag_36h11" ->
    "DICT_APRILTAG_36H11"), as :func:`vsd.sim_drivers.textures.aruco_dictionary` reads it."""
    upper = name.upper()
    return upper if upper.startswith("DICT_") else "DICT_" + upper


def mismatch(tracker: str, options: dict, kind: str, dictionary: str, marker_id: int,
             default_dictionary: str | None = None) -> tuple[str, str] | None:
    """``(key, problem)`` when ``tracker`` (with its raw ``[vision.options]``) cannot find a
    target of ``kind`` (with ``dictionary``/``marker_id`` for "aruco"); None when it can.
    ``default_dictionary``: the marker tracker's own default (its class attribute).  Trackers
    not in :data:`FINDS` are left to the tracker registry's own check."""
    finds = FINDS.get(tracker)
    if finds is None:
        return None
    template = options.get("template", "texture") if isinstance(options, dict) else "texture"
    if kind not in finds and not (tracker in FIRST_FRAME_TRACKERS and template == "first-frame"):
        who = ", ".join(sorted(t for t, kinds in FINDS.items() if kind in kinds))
        hint = (f'; or vision.options.template = "first-frame" with roi_px'
                if tracker in FIRST_FRAME_TRACKERS else "")
        return ("vision.tracker", f"{tracker!r} never finds a target.kind = {kind!r} target (it finds: "
                                  f"{', '.join(sorted(finds))}; trackers for {kind!r}: {who}{hint})")
    if tracker in MARKER_TRACKERS and kind == "aruco":
        raw = options.get("dictionary", default_dictionary) if isinstance(options, dict) else default_dictionary
        if isinstance(raw, str) and dictionary_name(raw) != dictionary_name(dictionary):
            source = "vision.options.dictionary" if "dictionary" in options else "its default"
            want, have = dictionary_name(raw), dictionary_name(dictionary)
            return ("vision.options.dictionary",
                    f"vision.tracker = {tracker!r} looks for {want} markers ({source}) but target.dictionary "
                    f'is {have}: set vision.options.dictionary = "{have}" or target.dictionary = "{want}"')
        ids = _marker_ids(options)
        if ids is not None and marker_id not in ids:
            key = "vision.options.markers" if "markers" in options else "vision.options.marker_id"
            return (key, f"vision.tracker = {tracker!r} looks for marker id {', '.join(map(str, sorted(ids)))} "
                         f"but target.marker_id is {marker_id}")
    return None


def _marker_ids(options: dict) -> set[int] | None:
    """The marker ids the tracker's options name (None: malformed, left to the tracker)."""
    if "markers" in options:
        layout = options["markers"]
        if not isinstance(layout, list):
            return None
        ids = {m.get("id") for m in layout if isinstance(m, dict)}
        return ids if ids and all(isinstance(i, int) and not isinstance(i, bool) for i in ids) else None
    mid = options.get("marker_id", 0)
    return {mid} if isinstance(mid, int) and not isinstance(mid, bool) else None
