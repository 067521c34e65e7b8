"""Env ids as callers give them (a bool mask, or integer ids in a tensor, array, list or range) as long indices on
a device, with one-line errors naming the input: the one rule of the simulator's and the task's resets."""

from __future__ import annotations

import torch


def _on(t, device: torch.device) -> bool:
    return isinstance(t, torch.Tensor) and t.device.type == device.type and device.index in (None, t.device.index)


def env_indices(env_ids, num_envs: int, device, name: str = "env_ids", assert_on_device: bool = True,
                distinct: bool = False) -> torch.Tensor:
    """``env_ids`` as 1-D long indices on ``device``: a bool mask of ``num_envs`` entries (its True envs) or integer
    indices in [0, num_envs); empty: none. ValueError naming ``name`` for other dtypes or shapes and for indices out
    of range. With ``assert_on_device``, indices in a tensor already on ``device`` are range-checked there by an
    assert, without waiting for the device (a RuntimeError on the CPU, a device-side assert on CUDA); otherwise,
    and for host values, on the host. Unchecked, indexing would wrap -1 to the last env. With ``distinct``, integer
    indices that repeat an env are refused too (a host read; a mask cannot repeat one and is not read)."""
    device = torch.device(device)
    ids = torch.as_tensor(env_ids)
    if ids.dtype == torch.bool:
        if ids.shape != (num_envs,):
            raise ValueError(f"{name} as a bool mask must have {num_envs} entries (one per env), got "
                             f"{list(ids.shape)}")
        return ids.to(device).nonzero().flatten()
    if ids.ndim != 1:
        raise ValueError(f"{name} must be 1-D (indices or a bool mask of {num_envs}), got shape {list(ids.shape)}")
    if ids.numel() == 0:  # [] is a float tensor: no env, whatever its dtype
        return ids.to(device, torch.long)
    if ids.dtype.is_floating_point or ids.dtype.is_complex:
        raise ValueError(f"{name} must be integer env indices or a bool mask, got dtype {ids.dtype}")
    if assert_on_device and _on(env_ids, device):
        torch._assert_async(((ids >= 0) & (ids < num_envs)).all(), f"{name} out of [0, {num_envs})")
    elif int(ids.min()) < 0 or int(ids.max()) >= num_envs:
        raise ValueError(f"{name} must be in [0, {num_envs}), got {int(ids.min())}..{int(ids.max())}")
    if distinct and len(torch.unique(ids)) != len(ids):
        raise ValueError(f"{name} must not repeat an env, got {len(ids)} ids of {len(torch.unique(ids))} envs")
    return ids.to(device, torch.long)
