"""``devices.cuda_missing``: the one rule for a CUDA device this machine lacks, as ``--device`` and a checkpoint's
``map_location`` apply it (the CPU here: CUDA's answers are patched in)."""

import pytest
import torch

from gennbv_warp.devices import cuda_missing


@pytest.fixture
def two_gpus(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)


def test_cpu_devices_and_present_gpus_are_fine(two_gpus):
    for device in ("cpu", torch.device("cpu"), "cuda", "cuda:0", "cuda:1", torch.device("cuda", 1)):
        assert cuda_missing(device) is None, device


def test_an_index_past_the_gpus_names_what_there_is(two_gpus):
    assert cuda_missing("cuda:2") == "this machine has 2 CUDA device(s), cuda:0 to cuda:1"


def test_no_cuda_at_all(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert cuda_missing("cuda") == cuda_missing("cuda:0") == "CUDA is not available here"
    assert cuda_missing("cpu") is None


def test_the_cli_and_the_checkpoint_loader_refuse_a_missing_index_in_one_line(two_gpus):
    from gennbv_warp.checkpoint import CheckpointError, _check_map_location
    from gennbv_warp.cli import UsageError, check_device

    with pytest.raises(UsageError, match=r"^--device cuda:5: this machine has 2 CUDA device\(s\), cuda:0 to cuda:1; "
                                         r"use --device cpu\.$"):
        check_device("cuda:5")
    check_device("cuda:1")
    with pytest.raises(CheckpointError, match=r"^ckpt\.pt: cannot load onto device 'cuda:3': this machine has 2 CUDA "
                                              r"device\(s\), cuda:0 to cuda:1; use device='cpu'$"):
        _check_map_location("ckpt.pt", "cuda:3")
    _check_map_location("ckpt.pt", torch.device("cuda", 1))
