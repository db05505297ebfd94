"""Compiled (numba) kernels of the control step, beside their numpy references.

The numpy implementations in :mod:`vsd.control` stay the reference: the kernels mirror them
operation for operation and tests/test_kernels.py checks they agree.  Modules:
``linalg`` (pseudo-inverse, least squares), ``geometry`` (interaction matrices, theta-u),
``laws`` (every law on arrays, plus reference-signature wrappers), ``step`` (the fused
servo command: prediction, law, twist mapping) and ``prepare`` (loading at start-up).
"""
