"""Isaac-Gym-style NBV tasks and their registry. Imported as ``gennbv_warp.tasks``."""

from .config import (
    ActionsCfg,
    AlgorithmCfg,
    CurriculumCfg,
    DomainRandCfg,
    EnvCfg,
    NBVTaskCfg,
    ObservationsCfg,
    PolicyCfg,
    RewardsCfg,
    RewardScales,
    RunnerCfg,
    ScenesCfg,
    cfg_from_dict,
    cfg_to_dict,
    set_by_path,
    update_cfg,
)

# the task classes and the registry import torch, rsl-rl and Warp: loaded on first use, so that importing the cfg
# dataclasses (``gennbv_warp.tasks.config``) stays light
_LAZY = {"BaseTask": "base_task", "SceneCurriculum": "curriculum", "scene_complexity": "curriculum",
         "NBVTask": "nbv_houses", "TASKS": "registry", "get_task_cfg": "registry", "make_task": "registry",
         "register_task": "registry", "set_seed": "seed", "task_names": "registry"}


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)


__all__ = [
    "TASKS", "ActionsCfg", "AlgorithmCfg", "BaseTask", "CurriculumCfg", "DomainRandCfg", "EnvCfg", "NBVTask",
    "NBVTaskCfg", "ObservationsCfg", "PolicyCfg", "RewardScales", "RewardsCfg", "RunnerCfg", "SceneCurriculum",
    "ScenesCfg", "cfg_from_dict", "cfg_to_dict", "get_task_cfg", "make_task", "register_task", "scene_complexity",
    "set_by_path", "set_seed", "task_names", "update_cfg",
]
