"""The files whose code ends up in a compiled kernel (importable without numba): a change in
any of them names a new cache directory (vsd.control.kernels._jit)."""

SOURCES = ("_jit.py", "_jit_sources.py", "linalg.py", "geometry.py", "laws.py", "step.py", "codes.py", "guard.py",
           "../pinv.py")
