"""gennbv-warp: batched next-best-view simulation and training with NVIDIA Warp and rsl-rl."""

import os as _os

__version__ = "0.1.0"

# From a source checkout (PYTHONPATH=<repo>, no install), the top-level kernels/ and tasks/ folders are found as
# gennbv_warp.kernels and gennbv_warp.tasks through this package's search path. Installed, setuptools' package-dir
# maps them into the package itself and this does nothing.
_root = _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__)))
if _os.path.isfile(_os.path.join(_root, "pyproject.toml")) and _os.path.isdir(_os.path.join(_root, "kernels")):
    __path__.append(_root)  # noqa: F821  (package __path__)
