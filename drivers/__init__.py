"""Real hardware drivers (installed as ``vsd.drivers``).  Loaded lazily by name; see vsd.registry."""
