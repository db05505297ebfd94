"""Simulated (interface-level) and emulated (protocol-level) hardware, installed as ``vsd.sim_drivers``."""
