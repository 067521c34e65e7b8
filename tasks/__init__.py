"""Isaac-Gym-style NBV tasks and their registry. Imported as ``gennbv_warp.tasks``."""

from .base_task import BaseTask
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
from .curriculum import SceneCurriculum, scene_complexity
from .nbv_houses import NBVTask
from .registry import TASKS, get_task_cfg, make_task, register_task, task_names

__all__ = [
    "TASKS", "ActionsCfg", "AlgorithmCfg", "BaseTask", "CurriculumCfg", "DomainRandCfg", "EnvCfg", "NBVTask",
    "NBVTaskCfg", "ObservationsCfg", "PolicyCfg", "RewardScales", "RewardsCfg", "RunnerCfg", "SceneCurriculum",
    "ScenesCfg", "cfg_from_dict", "cfg_to_dict", "get_task_cfg", "make_task", "register_task", "scene_complexity",
    "set_by_path", "task_names", "update_cfg",
]
