"""The learned NBV policy: a trained ``MultiSourceModel`` actor from a train.py checkpoint, acting with its mean.

An env whose last move was rejected (``sim.collided``: the camera stayed) gets a sample of the actor's own
distribution instead: from nearly the same observation the mean would ask for the same move again, and a policy can
stall asking for it (a mission's standoff grows the collision sphere beyond the trained one). Episodes without a
rejected move are the mean's alone."""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDict

from gennbv_warp.checkpoint import (
    CheckpointError,
    OBS_DTYPES,
    CheckpointMismatchError,
    check_state_dict,
    checkpoint_infos,
    compatibility_problems,
    load_checkpoint,
    resolve_model_cfg,
)
from gennbv_warp.policies import BLANKABLE

# The task settings that give the actor's actions and observations their meaning (section -> keys): a task that
# differs on one has the same shapes but moves in another action frame or sees through another camera. Not
# actions.orbit_gap / orbit_clearance: a mission grows them with its collision sphere (mission.run.orbit_margins).
MEANING_FIELDS = {
    "actions": ("mode", "orbit_step", "orbit_height", "aim_span", "aim_height", "pos_lo", "pos_hi", "margin",
                "pitch_range", "yaw_range", "discrete", "bins_per_dim"),
    "sim": ("res", "obs_res", "fov_deg", "move_waypoints"),
    "observations": ("orbit_frame",),
}


def blank_observations(obs: TensorDict, sources) -> TensorDict:
    """A copy of ``obs`` with ``sources`` blanked, as if the policy had no such input: the grid all unknown (probability
    0.5, the state channels' unknown one-hot; the cell centres kept), the frames black (misses), the pose history the
    newest pose alone (in slot 0). ``obs`` itself is not changed."""
    obs = obs.clone()
    if "grid" in sources and "grid" in obs.keys():
        grid = obs["grid"]
        grid[:, 0] = 0.5
        if grid.shape[1] > 4:  # observations.grid_states: channels 4-6 unknown / free / occupied
            grid[:, 4] = 1.0
            grid[:, 5:] = 0.0
    if "frames" in sources and "frames" in obs.keys():
        obs["frames"].zero_()
    if "poses" in sources and "poses" in obs.keys():
        poses = obs["poses"]
        newest = (poses[..., 5].sum(dim=1).long() - 1).clamp(min=0)
        current = poses[torch.arange(len(poses), device=poses.device), newest].clone()
        poses.zero_()
        poses[:, 0] = current
    return obs


class LearnedPolicy:
    """``NBVPolicy`` over a trained actor: ``act`` returns ``env.actions_to_poses(mean action)``.

    Attributes:
        model: the actor (``MultiSourceModel``), in eval mode on ``device``.
        task_name: the registry name the checkpoint was trained on.
        task_cfg: the task cfg it was trained with (nested dict). Build the evaluation task from it so that the
            observations match: ``make_task(policy.task_name, scenes=..., eval_views=V, cfg=policy.task_cfg)``.
        obs_shapes: {group: per-env shape} the actor expects.
    """

    name = "learned"
    task_frame = True  # its actions are moves of its task's own frame (``evaluate.planner_frame``)

    def __init__(self, model: torch.nn.Module, infos: dict, device: str = "cpu", path: str = "") -> None:
        self.model = model.to(device).eval()
        self.infos = infos
        self.task_name = infos.get("task", "nbv_houses")
        self.task_cfg = infos["task_cfg"]
        self.obs_shapes = {k: list(v) for k, v in infos["obs_shapes"].items()}
        self.device = device
        self.path = path
        self.blank: tuple[str, ...] = ()

    def blanking(self, sources) -> LearnedPolicy:
        """Act with the observation ``sources`` (of ``BLANKABLE``) blanked from now on (``blank_observations``: an
        input ablation, telling how much the actor uses each); its name says which. Returns the policy."""
        sources = tuple(dict.fromkeys(sources))
        unknown = [s for s in sources if s not in BLANKABLE]
        if unknown:
            raise ValueError(f"blank: {', '.join(unknown)} is not an observation source; choose from {BLANKABLE}")
        self.blank = sources
        self.name = f"learned, {' and '.join(sources)} blanked" if sources else type(self).name
        return self

    @classmethod
    def from_checkpoint(cls, path: str, device: str = "cpu") -> LearnedPolicy:
        """Rebuild the actor from a checkpoint written by train.py: loaded with ``weights_only=True``, its model and
        distribution classes taken from an allow-list only (``checkpoint.resolve_model_cfg``)."""
        from gennbv_warp.tasks import get_task_cfg

        data = load_checkpoint(path, map_location=device)
        infos = checkpoint_infos(data, path)
        try:  # a setting this version does not have: written by another version
            get_task_cfg(infos.get("task", "nbv_houses"), infos["task_cfg"])
        except (KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"Checkpoint {path}: its task cfg does not fit this version of gennbv-warp "
                                  f"({err.args[0] if err.args else err}).") from err
        dtypes = infos.get("obs_dtypes", {})
        obs = TensorDict(
            {g: torch.zeros(1, *shape, dtype=OBS_DTYPES.get(dtypes.get(g, "float32"), torch.float32))
             for g, shape in infos["obs_shapes"].items()},
            batch_size=[1],
        )
        missing = [k for k in ("train_cfg", "num_actions") if k not in infos]
        if missing:  # _check_infos lets them pass: resuming and soups read neither
            raise CheckpointError(f"Checkpoint {path}: its infos have no {' and no '.join(missing)}, which building "
                                  "the actor needs; it was not written by train.py of this package")
        train_cfg = infos["train_cfg"]
        model_class, model_cfg = resolve_model_cfg(train_cfg["actor"], path)
        try:
            model = model_class(obs, train_cfg["obs_groups"], "actor", int(infos["num_actions"]), **model_cfg)
        except (TypeError, ValueError, KeyError) as err:
            raise CheckpointError(f"Checkpoint {path}: its actor cannot be built ({err}).") from err
        check_state_dict(model, data["actor_state_dict"], "actor", path)
        weights = [v for v in data["actor_state_dict"].values() if v.is_floating_point()]
        broken = sum(int((~torch.isfinite(v)).sum()) for v in weights)
        if broken:
            warnings.warn(f"{path}: {broken} actor weights are NaN or infinite; its actions will not be finite.",
                          stacklevel=2)
        model.load_state_dict(data["actor_state_dict"], strict=True)
        return cls(model, infos, device, path)

    def reset(self, env) -> None:
        """Check that ``env`` acts and observes as the actor's training task did: the settings of
        ``MEANING_FIELDS``, then the observation shapes and action count (one-line ``CheckpointMismatchError``s)."""
        self._check_task_cfg(env)
        current = {"obs_shapes": {k: list(v.shape[1:]) for k, v in env.get_observations().items()},
                   "num_actions": env.num_actions}
        saved = {"obs_shapes": self.obs_shapes, "num_actions": int(self.infos["num_actions"])}
        problems = compatibility_problems(saved, current)
        if problems:
            raise CheckpointMismatchError(f"The task does not give the observations policy {self.path} was trained "
                                          f"on: {'; '.join(problems)}. Build the task with cfg=policy.task_cfg.")

    def _check_task_cfg(self, env) -> None:
        """One-line ``CheckpointMismatchError`` naming each setting of ``MEANING_FIELDS`` where ``env.cfg`` differs
        from the training task cfg (defaults filled in as ``make_task`` fills them); an env without a dataclass
        cfg (a stand-in) is checked by its shapes only."""
        import dataclasses

        from gennbv_warp.tasks import get_task_cfg
        from gennbv_warp.tasks.config import cfg_to_dict

        if not dataclasses.is_dataclass(getattr(env, "cfg", None)):
            return
        now, trained = cfg_to_dict(env.cfg), cfg_to_dict(get_task_cfg(self.task_name, self.task_cfg))
        diffs = [f"{s}.{k}: trained with {trained[s].get(k)!r}, the task has {now[s].get(k)!r}"
                 for s, keys in MEANING_FIELDS.items() if s in now and s in trained for k in keys
                 if now[s].get(k) != trained[s].get(k)]
        if diffs:
            raise CheckpointMismatchError(
                f"Policy {self.path or self.task_name}: the task does not act or observe as its training task did "
                f"({'; '.join(diffs)}); build the matching task with make_task(policy.task_name, scenes=..., "
                "eval_views=V, cfg=policy.task_cfg)")

    @torch.inference_mode()
    def act(self, env, obs: TensorDict) -> torch.Tensor:
        """Poses [N, 5] (world; metres, radians) from the actor's mean action, or where the env's last move was
        rejected from a sample of its distribution (torch's global generator; module docstring)."""
        obs = obs.to(self.device)
        if self.blank:
            obs = blank_observations(obs, self.blank)
        actions = self.model(obs)
        rejected = env.sim.collided.to(self.device).bool()[:, None]
        if bool(rejected.any()):
            actions = torch.where(rejected, self.model(obs, stochastic_output=True), actions)
        return env.actions_to_poses(actions.to(env.device))
