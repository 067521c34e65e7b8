"""Warp kernels and @wp.func helpers only: no state and no torch. Imported as ``gennbv_warp.kernels``."""
