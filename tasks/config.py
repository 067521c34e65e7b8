"""Task and training configuration: legged_gym-style nested dataclasses, with dict / dotted-key overrides.

``NBVTaskCfg`` has the sections ``env``, ``sim`` (the ``SimCfg`` of the simulator), ``actions``, ``observations``,
``rewards`` (with ``scales``), ``domain_rand``, ``curriculum``, ``scenes`` and ``teacher``. ``RunnerCfg`` holds
rsl-rl's runner, PPO and model settings and turns them into the dict ``OnPolicyRunner`` takes. Every length is in
metres, every angle in radians.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field

import yaml

from gennbv_warp.sim_config import SimCfg

# the rsl-rl model class of the actor and critic (``gennbv_warp.policies.model.MODEL_CLASS``; spelled out here so
# that this config module imports neither torch nor rsl-rl)
MODEL_CLASS = "gennbv_warp.policies.model:MultiSourceModel"
TEACHER_PPO_CLASS = "gennbv_warp.tasks.teacher:TeacherPPO"  # PPO with the teacher's imitation term
TEACHER_TARGETS, TEACHER_WEIGHTS = ("label", "shift"), ("flag", "gain")  # algorithm.teacher_target / teacher_weight


@dataclass
class EnvCfg:
    num_envs: int = 4096
    max_episode_length: int = 100  # views chosen per training episode (after the fixed first view)
    # extras["time_outs"] makes PPO bootstrap a timed-out step with V(s). Off: the pose history shows the step count, so
    # the time limit is part of the observed state, and bootstrapping would price the step penalty's tail as endless
    # (-0.05 / (1 - gamma) = -5 at step 100), which made one collision (an early end) look cheaper than flying on.
    send_timeouts: bool = False
    eval_views: int | None = None  # set by make_task(eval_views=V): evaluation mode (see NBVTask)
    # seed of the task's own generator (scene choice, domain randomization); train.py seeds python, numpy and torch
    # (the policy's init, PPO's sampling, the first episode lengths) with it too, + the rank
    seed: int = 0


@dataclass
class ActionsCfg:
    """5D pose actions in [-1, 1]: by default a move about the scene (``mode`` "orbit"), or GenNBV's absolute pose,
    mapped linearly into the box below (``mode`` "box").

    ``pos_lo`` / ``pos_hi`` None: the simulator's pose box (``sim.pose_lo/hi``, 20 x 20 x 10 m) shrunk by
    ``sim.collision_radius + margin`` so that an in-range action never collides with the box or the ground.
    """

    pos_lo: tuple[float, float, float] | None = None
    pos_hi: tuple[float, float, float] | None = None
    margin: float = 0.05
    pitch_range: tuple[float, float] = (-math.pi / 2, math.pi / 2)
    yaw_range: tuple[float, float] = (-math.pi, math.pi)  # the whole circle
    # Discrete variant (GenNBV's released code): actions are snapped to the nearest of bins_per_dim values per
    # dimension (x, y, z, pitch, yaw). Positions and pitch include both ends; yaw bins are spaced 2 pi / bins.
    discrete: bool = False
    bins_per_dim: tuple[int, int, int, int, int] = (10, 10, 10, 7, 12)
    # "box": the absolute pose in the box above (GenNBV's). "orbit": a move around the scene's footprint centre,
    # relative to the current azimuth (a_0 the azimuth step x orbit_step; a_1 the distance, the footprint radius plus
    # orbit_gap metres; a_2 the height, from orbit_height[0] x the scene's height to orbit_height[1] x the larger of its
    # height and footprint radius; a_3 / a_4 pitch / yaw offsets x aim_span
    # from looking at the aim point, aim_height x the scene's height above the centre); a constant action flies an
    # orbit; a move leaving from above the building, or clamped by the box onto its footprint, keeps
    # orbit_clearance metres over its footprint cylinder (tasks/orbit_actions.py).
    mode: str = "orbit"
    orbit_step: float = math.pi / 4
    orbit_gap: tuple[float, float] = (1.0, 8.0)
    orbit_height: tuple[float, float] = (0.2, 1.5)
    aim_span: tuple[float, float] = (math.pi / 4, math.pi / 4)
    aim_height: float = 0.5
    orbit_clearance: float = 1.0  # sim.collision_radius (0.5 m) plus 0.5 m


@dataclass
class ObservationsCfg:
    use_grid: bool = True  # grid [N, 4, R, R, R]: occupancy probability + voxel-centre xyz in [-1, 1]
    # grid channels 4-6 (grid [N, 7, R, R, R]): the cell's state one-hot, unknown / free / occupied (the paper's three
    # states). The probability alone hardly tells unknown from free where few rays passed: one ray's pass moves it
    # from 0.5 to 0.4875. train.py --init_from a checkpoint without them gives their weights zeros (it acts as it did).
    grid_states: bool = False
    # the grid and the pose history in the orbit frame of the current view (actions.mode "orbit"): about the aim
    # point, the camera on the +u axis, so that an unseen region's place reads as the azimuth step towards it
    # (tasks/orbit_observations.py); off: the world frame, at the scene's random yaw
    orbit_frame: bool = False
    use_frames: bool = True  # frames [N, K, 64, 64]: the last K grey frames ([N, 3 K, 64, 64] with frames="rgb")
    # "gray" | "rgb": the frames' colour; "rgb" renders with sim.color = "rgb" (the scenes' face / vertex / texture
    # colours), e.g. the paper's "Scan-RL's representation" row: use_grid=False, use_poses=False, frames="rgb"
    frames: str = "gray"
    use_poses: bool = True  # poses [N, T, 6]: normalised pose history + valid flag, zero-padded
    pose_history: int | None = None  # T; None: env.max_episode_length + 1 (every pose of a training episode)
    grid_dtype: str = "float32"  # "float16" / "bfloat16" halve the grid's rollout memory
    # the critic alone also sees the ground truth (training only; legged_gym's privileged observations): group
    # "privileged" [N, 2, R, R, R] uint8, the ground-truth cells still to cover and all ground-truth cells
    # (``Simulator.uncovered_into``). The actor's inputs and a checkpoint's policy are unchanged.
    privileged_critic: bool = False


@dataclass
class RewardScales:
    """A term ``_reward_<name>`` of the task is used when its scale here is non-zero (legged_gym's rule)."""

    coverage: float = 10.0  # x coverage increase (coverage in [0, 1])
    collision: float = -5.0  # x 1 on a colliding move (training also ends it); below the
    # about -2.5 that the step penalties after step 30 can still cost, so that ending an episode early never pays
    step: float = -0.05  # x 1 per step after step_penalty_after
    completion: float = 5.0  # x 1 when coverage >= completion_coverage (training also ends the episode)
    # x the coverage increase over the share still uncovered before the step (rewards.remaining_floor at least):
    # about the coverage term early in an episode, up to 1 / remaining_floor times it late, where the last views
    # find the few faces left (the FCR)
    remaining_coverage: float = 0.0
    action_bound: float = -0.1  # x the squared excess of the raw actions over [-1, 1], summed over the 5 dims


@dataclass
class RewardsCfg:
    scales: RewardScales = field(default_factory=RewardScales)
    step_penalty_after: int = 30
    remaining_floor: float = 0.05  # the uncovered share that scales.remaining_coverage divides by, at least
    completion_coverage: float = 0.99
    terminate_on_collision: bool = True
    terminate_on_completion: bool = True


@dataclass
class DomainRandCfg:
    """Per-env randomization at every reset (training only)."""

    randomize_scene: bool = True  # a scene index drawn uniformly from the pool
    randomize_yaw: bool = True
    yaw_range: tuple[float, float] = (-math.pi, math.pi)
    randomize_scale: bool = True
    scale_range: tuple[float, float] = (0.9, 1.0)


@dataclass
class CurriculumCfg:
    """Scene curriculum over house complexity (``tasks/curriculum.py``; training only). It replaces the uniform scene
    draw of ``domain_rand.randomize_scene``: levels of the pool ranked by ground-truth surface area."""

    enabled: bool = False
    num_levels: int = 5
    max_init_level: int = 1  # envs start at a level in [0, max_init_level]
    promote_coverage: float = 0.9  # final coverage >= this: one level up (past the top: a random level)
    demote_coverage: float = 0.6  # final coverage < this: one level down


@dataclass
class ScenesCfg:
    # a split name, a folder or a file (gennbv_warp.scenes.load_scenes), or a weighted mixture of them
    # "houses-train:0.5,structures-train:0.5" (tasks/mixture.py)
    spec: str | None = "houses-train"
    count: int | None = None  # None: the split's default count / every file; per entry of a mixture


@dataclass
class TeacherCfg:
    """The ground-truth teacher's labels (``tasks/teacher.py``; training only, read by ``algorithm.teacher_coef``)."""

    envs: int = 0  # envs labelled each step (the first ones); 0: no teacher
    candidates: int = 16  # the executed action and candidates - 1 perturbations of it
    sigma: float = 0.3  # the perturbations' std, action units
    res: int = 32  # image pixels of the scoring simulator


@dataclass
class NBVTaskCfg:
    env: EnvCfg = field(default_factory=EnvCfg)
    sim: SimCfg = field(default_factory=SimCfg)
    actions: ActionsCfg = field(default_factory=ActionsCfg)
    observations: ObservationsCfg = field(default_factory=ObservationsCfg)
    rewards: RewardsCfg = field(default_factory=RewardsCfg)
    domain_rand: DomainRandCfg = field(default_factory=DomainRandCfg)
    curriculum: CurriculumCfg = field(default_factory=CurriculumCfg)
    scenes: ScenesCfg = field(default_factory=ScenesCfg)
    teacher: TeacherCfg = field(default_factory=TeacherCfg)


# the top-level keys of NBVTaskCfg: a dotted override whose first key is one of these targets the task cfg
TASK_SECTIONS = tuple(f.name for f in dataclasses.fields(NBVTaskCfg))


# ---------------------------------------------------------------------------------------------------------------------
# Training (rsl-rl)


@dataclass
class AlgorithmCfg:
    """rsl-rl PPO arguments (rsl_rl.algorithms.PPO)."""

    class_name: str = "PPO"
    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.95  # a horizon of about 20 views: the return weighs early coverage as Mean AUC does
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 3e-4
    max_grad_norm: float = 1.0
    optimizer: str = "adam"
    use_clipped_value_loss: bool = True
    # "fixed": the learning rate stays at learning_rate (as Stable-Baselines3's PPO, which GenNBV used); "adaptive":
    # rsl-rl's KL schedule towards desired_kl (how each did: docs/training.md).
    schedule: str = "fixed"
    desired_kl: float = 0.01
    # One set of encoders for actor and critic (rsl-rl's option; Stable-Baselines3's default, which GenNBV used). The
    # critic then reuses the actor's embeddings of the same batch, which halves the encoder compute.
    share_cnn_encoders: bool = True
    use_mixed_precision: bool = True  # bf16 autocast of the update's forward pass and loss (rsl-rl's option)
    # > 0: PPO plus this x the squared error of the actor's mean against the task's teacher labels (tasks/teacher.py,
    # TeacherPPO; needs teacher.envs > 0)
    teacher_coef: float = 0.0
    teacher_target: str = "label"  # the mean's goal: "label" (the teacher's pick) or "shift" (the old mean moved by it)
    teacher_weight: str = "flag"  # "flag": labelled samples alike; "gain": by the pick's gain over the executed action


@dataclass
class PolicyCfg:
    """``MultiSourceModel`` arguments, shared by the actor and the critic; the actor adds the action distribution."""

    class_name: str = MODEL_CLASS
    hidden_dims: tuple[int, ...] = (256, 256)  # head MLP: 3 linear layers
    activation: str = "elu"
    embed_dim: int = 256
    grid_channels: tuple[int, ...] = (16, 32)
    frame_channels: tuple[int, ...] = (16, 32)
    pose_hidden_dims: tuple[int, ...] = (256,)
    # Conv3d / Conv2d kernels (strides 2, 2 / 4, 2), one a layer as the channels. Kernel = stride: patch
    # embeddings, the fastest on the GPU; MultiSourceModel's own defaults are (3, 3) / (8, 4). Three grid layers
    # (grid_channels (16, 32, 32), grid_kernels (2, 2, 2)) bring a grid_res 40 grid to the default one's Linear.
    grid_kernels: tuple[int, ...] = (2, 2)
    frame_kernels: tuple[int, ...] = (4, 2)
    channels_last: bool = True  # convolutions in the channels-last layout (same values; faster with cuDNN)
    # "gaussian": rsl-rl's GaussianDistribution; "beta": its BetaDistribution on [-1, 1].
    distribution: str = "gaussian"
    # "gaussian" only: the mean through tanh, so that it cannot drift past the box, where every sample is clamped to
    # the same pose (how it trained: docs/training.md).
    bounded_mean: bool = False
    init_std: float = 0.5  # "gaussian" only: initial std over the actions in [-1, 1]
    std_type: str = "log"  # "gaussian" only: learned log-std
    std_max: float | None = None  # "gaussian" only: cap on the std (rsl-rl's std_range), so PPO cannot lean on noise


@dataclass
class RunnerCfg:
    num_steps_per_env: int = 24
    max_iterations: int = 1500
    save_interval: int = 50
    experiment_name: str = "nbv_houses"
    run_name: str = ""
    logger: str = "tensorboard"  # or "wandb"
    wandb_project: str = "gennbv_warp"
    check_for_nan: bool = True
    torch_compile_mode: str | None = None  # rsl-rl's torch.compile of actor and critic ("default", ...)
    algorithm: AlgorithmCfg = field(default_factory=AlgorithmCfg)
    policy: PolicyCfg = field(default_factory=PolicyCfg)

    def to_rsl(self, obs_groups: list[str], critic_only: tuple[str, ...] | list[str] = ()) -> dict:
        """The ``train_cfg`` dict of rsl-rl's ``OnPolicyRunner``: actor and critic see ``obs_groups``, the critic
        ``critic_only`` as well (after them: it borrows the actor's encoders of the shared groups)."""
        model = cfg_to_dict(self.policy)
        kind, init_std, std_type = model.pop("distribution"), model.pop("init_std"), model.pop("std_type")
        bounded_mean, std_max = model.pop("bounded_mean"), model.pop("std_max")
        if kind == "beta":
            distribution = {"class_name": "BetaDistribution", "action_range": [-1.0, 1.0]}
            bounded_mean = False
        elif kind == "gaussian":
            distribution = {"class_name": "GaussianDistribution", "init_std": init_std, "std_type": std_type}
            if std_max is not None:
                distribution["std_range"] = [1e-6, float(std_max)]
        else:
            raise ValueError(f"policy.distribution must be 'beta' or 'gaussian', got {kind!r}")
        actor = dict(model, distribution_cfg=distribution, bounded_mean=bounded_mean)
        logger = self.logger
        if logger == "wandb":
            logger = {"class_name": "WandbLogWriter", "project_name": self.wandb_project}
        return {
            "num_steps_per_env": self.num_steps_per_env,
            "save_interval": self.save_interval,
            "experiment_name": self.experiment_name,
            "run_name": self.run_name,
            "logger": logger,
            "check_for_nan": self.check_for_nan,
            "obs_groups": {"actor": list(obs_groups), "critic": [*obs_groups, *critic_only]},
            "torch_compile_mode": self.torch_compile_mode,
            "algorithm": self._algorithm_dict(),
            "actor": actor,
            "critic": dict(model),
        }

    def _algorithm_dict(self) -> dict:
        """PPO's arguments; with ``teacher_coef`` > 0 the class is ``TeacherPPO``, which takes the ``teacher_*``."""
        alg = cfg_to_dict(self.algorithm)
        teacher = {k: alg.pop(k) for k in ("teacher_coef", "teacher_target", "teacher_weight")}
        if teacher["teacher_coef"] > 0.0:
            alg.update(class_name=TEACHER_PPO_CLASS, **teacher)
        return alg


# ---------------------------------------------------------------------------------------------------------------------
# Dict conversion and overrides


def plain(value):
    """Tuples to lists in nested dicts and lists: YAML/JSON-safe, weights_only-safe, and tuples compare equal to the
    lists of a YAML/JSON round trip."""
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    return value


def cfg_to_dict(cfg) -> dict:
    """A dataclass cfg as nested plain dicts (tuples become lists, so the dict is YAML/JSON-safe)."""
    return plain(dataclasses.asdict(cfg))


def update_cfg(cfg, overrides: dict, prefix: str = ""):
    """Apply nested ``overrides`` ({"sim": {"res": 32}, ...}) to the dataclass ``cfg`` in place and return it.

    Unknown keys raise ``KeyError`` naming the full dotted key; values are coerced to the field's current type
    (lists to tuples, ints to floats, YAML strings like "16", "true", "[1, 2]" parsed).
    """
    types = {f.name: str(f.type) for f in dataclasses.fields(cfg)}
    names = set(types)
    for key, value in overrides.items():
        if key not in names:
            raise KeyError(f"Unknown config key '{prefix}{key}'; valid keys here: {sorted(names)}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current):
            if dataclasses.is_dataclass(value):
                value = dataclasses.asdict(value)
            if not isinstance(value, dict):
                raise TypeError(f"Config key '{prefix}{key}' is a section; give a dict, not {value!r}")
            update_cfg(current, value, f"{prefix}{key}.")
        else:
            setattr(cfg, key, _coerce(value, current, f"{prefix}{key}", types[key]))
    return cfg


def set_by_path(cfg, dotted: str, value) -> None:
    """``set_by_path(cfg, "sim.res", "16")``: one override by dotted key (the value may be a YAML string)."""
    parts = dotted.split(".")
    nested = value
    for part in reversed(parts):
        nested = {part: nested}
    update_cfg(cfg, nested)


def apply_overrides(task_cfg, runner_cfg, items) -> None:
    """Apply ``--set`` items ``KEY=VALUE``: keys of a task section (``TASK_SECTIONS``) go to ``task_cfg``, the rest to
    ``runner_cfg``. Raises ValueError for an item without ``=``, KeyError / TypeError as ``set_by_path``."""
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"expected KEY=VALUE, got {item!r}")
        set_by_path(task_cfg if key.split(".")[0] in TASK_SECTIONS else runner_cfg, key, value)


def cfg_from_dict(cls, data: dict):
    """Build the dataclass ``cls`` from a (possibly partial) nested dict, e.g. a checkpoint's saved task cfg."""
    return update_cfg(cls(), copy.deepcopy(data))


def _annotated_default(annotation: str):
    """A stand-in default of the type a field's annotation names before ``| None`` (for a field whose default is
    None): 0 for int, 0.0 for float, a tuple of its fixed length for tuple[...], else None (no check; also for a
    ``tuple[x, ...]`` of any length)."""
    base = annotation.split("|")[0].strip()
    if base in ("int", "float"):
        return 0 if base == "int" else 0.0
    if base.startswith("tuple[") and "..." not in base:
        return (0.0,) * len(base[len("tuple["):-1].split(","))
    return None


def _coerce(value, current, key: str, annotation: str = ""):
    if isinstance(value, str) and value == "null" and "None" in annotation:
        return None
    if isinstance(value, str) and not isinstance(current, str):
        text, value = value, yaml.safe_load(value)
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" (no dot) as a string; Python's float does not
            try:
                value = float(text)
            except ValueError:
                pass
    if value is None:
        if current is not None and "None" not in annotation:
            raise TypeError(f"Config key '{key}' cannot be null")
        return None
    if current is None:
        current = _annotated_default(annotation)
        if current is None:
            return tuple(value) if isinstance(value, list) else value
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise TypeError(f"Config key '{key}' expects true/false, got {value!r}")
        return value
    if isinstance(current, (int, float)) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"Config key '{key}' expects a number, got {value!r}")
        if isinstance(current, int) and not float(value).is_integer():
            raise TypeError(f"Config key '{key}' expects an integer, got {value!r}")
        return float(value) if isinstance(current, float) else int(value)
    if isinstance(current, tuple):
        if not isinstance(value, (list, tuple)):
            raise TypeError(f"Config key '{key}' expects a list, got {value!r}")
        if current and "..." not in annotation and len(value) != len(current):
            raise TypeError(f"Config key '{key}' expects a list of {len(current)} values, got {list(value)!r}")
        return tuple(value)
    return value
