"""Kernels compiled again with a cap on their registers a thread (Warp's ``cuda_max_registers``, CUDA's
``__maxnreg__``; the CPU ignores it): the same code in a module of its own. A BVH walk keeps its stack in local
memory and waits on it, so more resident warps can pay for a few spilled registers (``SimCfg.cast_max_registers``,
docs/performance.md, row 23)."""

import warp as wp

_VARIANTS: dict = {}


def register_capped(kernel: wp.Kernel, cap: int | None) -> wp.Kernel:
    """``kernel`` compiled with at most ``cap`` registers a thread (``kernel`` itself for None), built once."""
    if cap is None:
        return kernel
    key = (kernel.key, int(cap))
    if key not in _VARIANTS:
        _VARIANTS[key] = wp.kernel(kernel.func, name=f"{kernel.func.__name__}_r{int(cap)}", module="unique",
                                   enable_backward=False, cuda_max_registers=int(cap))
    return _VARIANTS[key]
