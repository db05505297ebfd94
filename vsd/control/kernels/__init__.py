"""Compiled (numba) kernels of the control step, beside their numpy references.

The numpy implementations in :mod:`vsd.control` stay the reference: the kernels mirror them
operation for operation and tests/test_kernels.py checks they agree.  Modules:
``linalg`` (pseudo-inverse, least squares), ``geometry`` (interaction matrices, theta-u),
``laws`` (every law on arrays, plus reference-signature wrappers), ``step`` (the fused
servo command: pose-history lookup, prediction, law, twist/joint mapping), ``codes`` (its
status codes, importable without numba) and ``prepare`` (loading at start-up without ever
compiling in the daemon's process: a stamped warm cache or a background build).
"""
