"""Whether this machine has the torch device a user names: the one rule the command lines' ``--device`` and the
checkpoint loader's ``map_location`` share."""

from __future__ import annotations


def cuda_missing(device) -> str | None:
    """Why this machine cannot use ``device`` (a torch device or its name) when it is a CUDA device: no CUDA, or an
    index past its devices; None for a CPU device or a CUDA one it has. The caller says what to use instead."""
    import torch

    d = torch.device(device)
    if d.type != "cuda":
        return None
    if not torch.cuda.is_available():
        return "CUDA is not available here"
    count = torch.cuda.device_count()
    if d.index is not None and d.index >= count:
        return f"this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}"
    return None
