"""The task registry: a name -> (task class, default cfg) table and ``make_task``, as legged_gym's task_registry."""

from __future__ import annotations

import copy
import dataclasses
import os
from dataclasses import dataclass
from typing import Callable

from .config import NBVTaskCfg, update_cfg
from .nbv_houses import NBVTask


@dataclass(frozen=True)
class TaskEntry:
    task_class: type
    cfg_factory: Callable[[], object]
    description: str = ""


TASKS: dict[str, TaskEntry] = {}


def register_task(name: str, task_class: type, cfg_factory: Callable[[], object], description: str = "") -> None:
    """Add a task under ``name``; ``cfg_factory()`` returns its default cfg (a fresh dataclass instance)."""
    TASKS[name] = TaskEntry(task_class, cfg_factory, description)


def task_names() -> list[str]:
    return sorted(TASKS)


def get_task_cfg(name: str, cfg=None, **overrides):
    """The resolved cfg of task ``name``: its defaults, then ``cfg`` (a cfg object or a nested dict, e.g. the one
    saved in a checkpoint), then ``overrides`` (nested dicts per section, e.g. ``sim={"res": 32}``)."""
    if name not in TASKS:
        raise KeyError(f"Unknown task '{name}'. Registered tasks: {', '.join(task_names())}")
    base = TASKS[name].cfg_factory()
    if cfg is not None:
        if dataclasses.is_dataclass(cfg):
            base = copy.deepcopy(cfg)
        elif isinstance(cfg, dict):
            update_cfg(base, copy.deepcopy(cfg))
        else:
            raise TypeError(f"cfg must be a task cfg dataclass or a dict, got {type(cfg).__name__}")
    return update_cfg(base, overrides)


def make_task(name: str, num_envs: int | None = None, device: str = "cpu", scenes=None, eval_views: int | None = None,
              cfg=None, **overrides):
    """Build the registered task ``name`` (see docs/architecture.md, Task API).

    Args:
        num_envs: None: ``cfg.env.num_envs`` in training, ``len(scenes)`` in evaluation mode.
        scenes: a list of ``Scene`` or a ``SceneMixture``; None loads ``cfg.scenes.spec``, a split, a folder or a
            weighted mixture ``name:w,name:w`` (``tasks/mixture.py``; ``count = cfg.scenes.count`` per entry); a
            str or path is such a spec (it replaces ``cfg.scenes.spec``).
        device: "cpu", "cuda", "cuda:0" or a ``torch.device``.
        eval_views: V makes an evaluation task (episodes of exactly V views, no auto-reset, no randomization,
            colliding moves rejected and counted, env i on scene i % len(scenes)).
        cfg: a cfg object or nested dict applied over the task's defaults (e.g. a checkpoint's task cfg).
        overrides: nested dicts per cfg section, e.g. ``sim={"res": 32}, observations={"use_frames": False}``.
    """
    cfg = get_task_cfg(name, cfg, **overrides)
    if eval_views is not None:
        cfg.env.eval_views = int(eval_views)
    if isinstance(scenes, (str, os.PathLike)):  # a spec, loaded (and recorded in the cfg) as cfg.scenes.spec is
        cfg.scenes.spec, scenes = os.fspath(scenes), None
    if isinstance(scenes, dict):
        raise TypeError(f"make_task: scenes must be a list of Scene, a SceneMixture or a spec string, got a dict; "
                        f"scene settings go in cfg={{'scenes': {scenes!r}}}")
    if scenes is None:
        if cfg.scenes.spec is None:
            raise ValueError(f"Task '{name}' needs scenes: pass scenes=[...] (Scene objects) or scenes=SPEC (a split, "
                             "folder, file or mixture), or --scenes SPEC on the command line.")
        from .mixture import load_mixture

        scenes = load_mixture(cfg.scenes.spec, count=cfg.scenes.count)
    if num_envs is not None:
        cfg.env.num_envs = int(num_envs)
    elif cfg.env.eval_views is not None:
        cfg.env.num_envs = len(scenes)
    return TASKS[name].task_class(cfg, scenes, device=device)


def _mesh_folder_cfg() -> NBVTaskCfg:
    cfg = NBVTaskCfg()
    cfg.scenes.spec = None  # any folder, given with --scenes
    cfg.scenes.count = None
    return cfg


register_task("nbv_houses", NBVTask, NBVTaskCfg, "procedural houses of the houses-train split")
register_task("nbv_mesh_folder", NBVTask, _mesh_folder_cfg, "any folder of meshes passed with --scenes")
