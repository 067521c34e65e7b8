"""Warp kernels, @wp.func helpers and their @wp.struct argument bundles only: no state and no torch. Imported as
``gennbv_warp.kernels``."""
