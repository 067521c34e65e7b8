"""Isaac-Gym-style NBV tasks and their registry. Imported as ``gennbv_warp.tasks``."""

from .base_task import BaseTask
from .config import (
    ActionsCfg,
    AlgorithmCfg,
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
from .nbv_houses import NBVTask
from .registry import TASKS, get_task_cfg, make_task, register_task, task_names

__all__ = [
    "TASKS", "ActionsCfg", "AlgorithmCfg", "BaseTask", "DomainRandCfg", "EnvCfg", "NBVTask", "NBVTaskCfg",
    "ObservationsCfg", "PolicyCfg", "RewardScales", "RewardsCfg", "RunnerCfg", "ScenesCfg", "cfg_from_dict",
    "cfg_to_dict", "get_task_cfg", "make_task", "register_task", "set_by_path", "task_names", "update_cfg",
]
