"""``vsd replay``: the control step run again on a recording (issue 12).

* :mod:`vsd.replay.recording` reads a ``vsd run --record`` MCAP file (the independent ``mcap``
  reader): its metadata, the per-cycle records, the raw frames;
* :mod:`vsd.replay.engine` rebuilds the controller from the recorded config (plus overrides)
  and feeds it the recorded cycles in order, the measurements re-made by the tracker from the
  raw frames when they were recorded (else the recorded measurements); nothing moves, no
  driver is opened;
* :mod:`vsd.replay.compare` finds the first divergence between recorded and replayed values;
* :mod:`vsd.replay.plot` draws recorded against replayed commands.
"""
