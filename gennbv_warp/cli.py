"""What the command lines (train.py, play.py, ``python -m gennbv_warp.evaluate``) share: the project's errors as one
line and exit code 2, up-front checks of numeric arguments and ``--set`` values, and a help formatter."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import warnings
from typing import Callable

_PYTHON_FORMATWARNING = warnings.formatwarning


class UsageError(ValueError):
    """A command-line argument or setting that cannot be used; the message names it and says why."""


def project_errors() -> tuple[type[BaseException], ...]:
    """The exceptions a command line reports as one line: its own checks, checkpoints, scenes, and the ValueErrors
    of config values the task or simulator refuses."""
    from gennbv_warp.checkpoint import CheckpointError
    from gennbv_warp.scenes.loaders import SceneError

    return UsageError, CheckpointError, SceneError, ValueError


def run_cli(main: Callable, prog: str, argv: list[str] | None = None) -> int:
    """``main(argv)``; a project error is printed as ``<prog>: error: <message>`` on stderr and gives exit code 2, a
    file that cannot be read or written (``OSError``) as ``<prog>: error: <path>: <reason>`` with code 2, and Ctrl-C
    as ``<prog>: interrupted`` with code 130 (no traceback)."""
    try:
        main(argv)
    except project_errors() as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        where = f"{err.filename}: " if err.filename else ""
        print(f"{prog}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return 0


def add_up_arg(parser: argparse.ArgumentParser) -> None:
    """``--up auto|y|z``: the up axis of the mesh files in ``--scenes`` (train.py, play.py, evaluate)."""
    parser.add_argument("--up", choices=("auto", "y", "z"), default="auto",
                        help="up axis of mesh files in --scenes (auto: from the file format)")


def add_res_arg(parser: argparse.ArgumentParser) -> None:
    """``--res N``: the baselines' camera (play.py, evaluate); a checkpoint keeps the camera it was trained with."""
    parser.add_argument("--res", type=int, default=None, metavar="N",
                        help="camera resolution N x N of the baselines (default: the task's, 64); a checkpoint sees "
                             "through its training camera, so score a CPU-trained one against baselines at its --res")


def check_res(res: int | None, task_cfg: dict) -> None:
    """``UsageError`` where ``--res`` asks a checkpoint for a camera other than the one it was trained with."""
    from gennbv_warp.sim_config import SimCfg

    trained = int(task_cfg.get("sim", {}).get("res", SimCfg.res))
    if res is not None and res != trained:
        raise UsageError(f"--res {res}: this checkpoint was trained with a {trained}² camera and sees through it "
                         f"(drop --res, or give --res {trained})")


def require_at_least(args: argparse.Namespace, minimum: float, *names: str) -> None:
    """Raise ``UsageError`` for the first ``--name`` among ``names`` that is set (not None) and below ``minimum``."""
    for name in names:
        value = getattr(args, name)
        if value is not None and value < minimum:
            raise UsageError(f"--{name} {value}: must be >= {minimum}")


def check_device(device: str) -> None:
    """``UsageError`` for a ``--device`` this machine cannot run: CUDA where there is none, a CUDA index it does not
    have, or not cpu / cuda / cuda:<i>."""
    from gennbv_warp.devices import cuda_missing

    if device == "cpu":
        return
    if not (device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit())):
        raise UsageError(f"--device {device}: expected cuda, cuda:<i> or cpu")
    missing = cuda_missing(device)
    if missing:
        raise UsageError(f"--device {device}: {missing}; use --device cpu.")


def check_task(name: str | None) -> None:
    """``UsageError`` for a ``--task`` that is not in the registry (None: the default)."""
    from gennbv_warp.tasks import task_names

    if name is not None and name not in task_names():
        raise UsageError(f"--task {name}: no such task; registered: {', '.join(task_names())}")


def file_in_the_way(folder: str) -> str | None:
    """The file that stops ``folder`` from being (or being made) a folder: ``folder`` itself, or the nearest of its
    parents that exists, when that is not a folder; else None. Paths keep the form given (relative or absolute)."""
    above = os.fspath(folder)
    while above and not os.path.exists(above):
        parent = os.path.dirname(above)
        if parent == above:
            return None
        above = parent
    return above if above and not os.path.isdir(above) else None


def image_path(path: str, shown: str | None = None) -> str:
    """The image file matplotlib writes for ``path``: ``path + ".png"`` where its name has no suffix (matplotlib's
    default format), else ``path``, whose suffix must be a format matplotlib writes (``ValueError`` naming ``shown``,
    or ``path``)."""
    from matplotlib.backend_bases import FigureCanvasBase

    suffix = os.path.splitext(path)[1]
    if not suffix:
        return path + ".png"
    formats = FigureCanvasBase.get_supported_filetypes()
    if suffix[1:].lower() not in formats:
        raise ValueError(f"{shown or path}: '{suffix}' is not an image format matplotlib can write "
                         f"(supported: {', '.join(sorted(formats))})")
    return path


def check_output_folder(flag: str, path: str) -> None:
    """``UsageError`` naming ``flag`` for an output folder that cannot be one: an existing file, a path under a file,
    or a place where no file can be made (``_check_writable``). A folder that does not exist yet is fine: it is
    created when the first file is written."""
    target = os.path.abspath(path)
    above = file_in_the_way(target)
    if above is not None:
        reason = "is a file, not a folder" if above == target else f"{above} is a file, not a folder"
        raise UsageError(f"{flag} {path}: {reason}")
    _check_writable(flag, path, target)


def _check_writable(flag: str, path: str, folder: str) -> None:
    """``UsageError`` naming ``flag`` and ``path`` where no file can be made in ``folder`` or, while it does not
    exist, its nearest existing parent: a probe file, since permissions alone miss read-only and special file
    systems (and root passes them all)."""
    while not os.path.exists(folder):
        folder = os.path.dirname(folder)
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise UsageError(f"{flag} {path}: cannot write in {folder} ({err.strerror or err})") from None


def check_output_file(flag: str, path: str | None, new_folders: bool = True) -> None:
    """``UsageError`` naming ``flag`` for an output file that cannot be written, checked before the work: a folder
    (or a path ending in a separator), a path under a file, or a place where no file can be made; a folder that
    does not exist yet is created by the writer, or with ``new_folders=False`` (a writer that makes none) refused."""
    if path is None:
        return
    target = os.path.abspath(path)
    if os.path.isdir(target) or path.endswith(("/", os.sep)):
        raise UsageError(f"{flag} {path}: names a folder, not a file to write")
    above = file_in_the_way(os.path.dirname(target))
    if above is not None:
        raise UsageError(f"{flag} {path}: {above} is a file, not a folder")
    folder = os.path.dirname(target)
    _check_writable(flag, path, folder)
    if not new_folders and not os.path.isdir(folder):
        raise UsageError(f"{flag} {path}: the folder {folder} does not exist")


def check_distinct_outputs(**outputs: str | None) -> None:
    """``UsageError`` where two output flags (keyword: flag name without dashes, value: path or None) name the same
    file: the second would overwrite the first."""
    seen: dict[str, str] = {}
    for flag, path in outputs.items():
        if path is None:
            continue
        key = os.path.realpath(path)
        if key in seen:
            raise UsageError(f"--{seen[key]} and --{flag} both write {path}: give each its own file")
        seen[key] = flag


def warning_line(message, category, filename, lineno, line=None) -> str:
    """``warnings.formatwarning`` of the command lines: the project's own warnings as one line ``warning: <message>``
    (not the file, line and source that raised them); other packages' as Python formats them."""
    import gennbv_warp

    if os.path.abspath(filename).startswith(tuple(os.path.join(os.path.abspath(p), "") for p in gennbv_warp.__path__)):
        return f"warning: {message}\n"
    return _PYTHON_FORMATWARNING(message, category, filename, lineno, line)


LR_SCHEDULES = ("fixed", "adaptive")  # rsl-rl's PPO learning-rate schedules (any other name would act as "fixed")
LOGGERS = ("tensorboard", "wandb")  # RunnerCfg.logger
COMPILE_MODES = (None, "default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")  # torch.compile's

# --set keys that must be >= 1 (a count, a size or an interval), and those that must be > 0. The sim.* keys are
# ``SimCfg.validate``'s (``check_settings``).
_AT_LEAST_ONE = (
    "env.num_envs", "env.max_episode_length",
    "observations.pose_history", "curriculum.num_levels", "scenes.count",
    "runner.num_steps_per_env", "runner.max_iterations", "runner.save_interval",
    "runner.algorithm.num_learning_epochs", "runner.algorithm.num_mini_batches",
    "runner.policy.embed_dim",
)
_POSITIVE = (
    "runner.algorithm.learning_rate", "runner.algorithm.clip_param", "runner.algorithm.max_grad_norm",
    "runner.policy.init_std",
)
# --set keys with other bounds: (key, the rule as shown, the test); None passes (desired_kl: rsl-rl's
# "no KL schedule").
_IN_RANGE = (
    ("runner.algorithm.gamma", "in (0, 1]", lambda v: 0 < v <= 1),
    ("runner.algorithm.lam", "in [0, 1]", lambda v: 0 <= v <= 1),
    ("runner.algorithm.value_loss_coef", ">= 0", lambda v: v >= 0),
    ("runner.algorithm.desired_kl", "> 0", lambda v: v > 0),
    ("domain_rand.yaw_range", "[low, high] with low <= high", lambda v: v[0] <= v[1]),
    ("domain_rand.scale_range", "[low, high] with 0 < low <= high", lambda v: 0 < v[0] <= v[1]),
)


def check_settings(task_cfg, runner_cfg) -> None:
    """Raise ``UsageError`` naming the first ``sim`` setting ``SimCfg.validate`` refuses, or setting of
    ``_AT_LEAST_ONE`` / ``_POSITIVE`` / ``_IN_RANGE`` that is out of range (a zero save interval or mini-batch count
    would otherwise fail deep inside rsl-rl), a reward scale or rollout size rsl-rl cannot use
    (``check_rewards_and_rollout``), a teacher setting out of place, a name rsl-rl or torch does not know (schedule,
    logger, compile mode), a network the observations cannot feed (``check_network``), a negative curriculum start
    level or an evaluation view budget (``env.eval_views``)."""
    from gennbv_warp.sim_config import SimCfgError
    from gennbv_warp.tasks.config import TEACHER_TARGETS, TEACHER_WEIGHTS

    try:
        task_cfg.sim.validate()  # the simulator's own rules, named as --set takes them
    except SimCfgError as err:
        raise UsageError(f"sim.{err.field}={_shown(err.value)}: must be {err.rule}") from None
    for key in _AT_LEAST_ONE + _POSITIVE:
        value = _get(task_cfg, runner_cfg, key)
        if value is None or isinstance(value, bool):
            continue
        low_ok = value >= 1 if key in _AT_LEAST_ONE else value > 0
        if not low_ok:
            shown = key.removeprefix("runner.")
            raise UsageError(f"{shown}={value}: must be {'>= 1' if key in _AT_LEAST_ONE else '> 0'}")
    for key, rule, test in _IN_RANGE:
        value = _get(task_cfg, runner_cfg, key)
        if value is not None and not test(value):
            raise UsageError(f"{key.removeprefix('runner.')}={_shown(value)}: must be {rule}")
    check_rewards_and_rollout(task_cfg, runner_cfg)
    alg = runner_cfg.algorithm
    if alg.teacher_coef < 0:
        raise UsageError(f"algorithm.teacher_coef={alg.teacher_coef}: must be >= 0")
    for key, value, choices in (("algorithm.teacher_target", alg.teacher_target, TEACHER_TARGETS),
                                ("algorithm.teacher_weight", alg.teacher_weight, TEACHER_WEIGHTS),
                                ("algorithm.schedule", alg.schedule, LR_SCHEDULES),
                                ("logger", runner_cfg.logger, LOGGERS),
                                ("torch_compile_mode", runner_cfg.torch_compile_mode, COMPILE_MODES)):
        if value not in choices:
            raise UsageError(f"{key}={value!r}: must be one of {', '.join(map(str, choices))}")
    if task_cfg.teacher.envs > task_cfg.env.num_envs:
        raise UsageError(f"teacher.envs={task_cfg.teacher.envs}: must be <= env.num_envs ({task_cfg.env.num_envs}; "
                         "--num_envs)")
    if (alg.teacher_coef > 0) != (task_cfg.teacher.envs > 0):
        raise UsageError(f"algorithm.teacher_coef={alg.teacher_coef} and "
                         f"teacher.envs={task_cfg.teacher.envs}: the teacher's labels and their loss go together "
                         "(set both > 0, or neither)")
    check_network(task_cfg, runner_cfg.policy)
    if task_cfg.curriculum.max_init_level < 0:
        raise UsageError(f"curriculum.max_init_level={task_cfg.curriculum.max_init_level}: must be >= 0")
    if task_cfg.env.eval_views:
        raise UsageError(f"env.eval_views={task_cfg.env.eval_views}: the evaluation's view budget (play.py --views); "
                         "in training it would turn the task into evaluation mode (no resets, no randomization)")


def check_rewards_and_rollout(task_cfg, runner_cfg) -> None:
    """``UsageError`` for a reward scale that is not finite, or more mini-batches than the rollout has samples
    (rsl-rl would refuse it only after the envs are built, without the numbers)."""
    for field in dataclasses.fields(task_cfg.rewards.scales):
        scale = getattr(task_cfg.rewards.scales, field.name)
        if not math.isfinite(scale):
            raise UsageError(f"rewards.scales.{field.name}={scale}: must be a finite number")
    samples = task_cfg.env.num_envs * runner_cfg.num_steps_per_env
    batches = runner_cfg.algorithm.num_mini_batches
    if batches > samples:
        raise UsageError(f"algorithm.num_mini_batches={batches}: more than the rollout's {samples} samples "
                         f"(num_envs {task_cfg.env.num_envs} x num_steps_per_env {runner_cfg.num_steps_per_env})")


def _shown(value):
    """A setting as ``--set`` takes it: tuples as lists."""
    return list(value) if isinstance(value, tuple) else value


def check_network(task_cfg, policy) -> None:
    """``UsageError`` for a network the observations cannot feed: conv kernels that leave nothing of
    ``sim.grid_res`` / ``sim.obs_res`` (or pad negatively) or are wider than their layer's input, a layer of no
    units, or a std cap of 0 or below."""
    from gennbv_warp.policies.model import FrameEncoder, GridEncoder, conv_problem, layers_problem, oversized_kernel

    obs, sim = task_cfg.observations, task_cfg.sim
    convs = (("grid_kernels", "sim.grid_res", sim.grid_res, GridEncoder.strides, obs.use_grid),
             ("frame_kernels", "sim.obs_res", sim.obs_res, FrameEncoder.strides, obs.use_frames and sim.obs_res >= 8))
    for key, size_key, size, strides, used in convs:  # frames under 8 px go to an MLP (``model.make_encoder``)
        if not used:
            continue
        channels_key = key.replace("kernels", "channels")
        kernels, channels = list(getattr(policy, key)), list(getattr(policy, channels_key))
        problem = layers_problem(channels, kernels, strides)
        if problem is not None:
            raise UsageError(f"policy.{channels_key}={channels} and policy.{key}={kernels}: {problem}")
        problem = conv_problem(size, kernels, strides) or oversized_kernel(size, kernels, strides)
        if problem is not None:
            raise UsageError(f"policy.{key}={kernels} with {size_key}={size}: {problem}")
    for key in ("hidden_dims", "pose_hidden_dims", "grid_channels", "frame_channels"):
        units = list(getattr(policy, key))
        if not units or min(units) < 1:
            raise UsageError(f"policy.{key}={units}: needs at least one layer, each of >= 1 units")
    if policy.std_max is not None and not policy.std_max > 0:
        raise UsageError(f"policy.std_max={policy.std_max}: must be > 0 (or null: no cap)")


def _get(task_cfg, runner_cfg, key: str):
    parts = key.split(".")
    obj = runner_cfg if parts[0] == "runner" else task_cfg
    for part in parts[1:] if parts[0] == "runner" else parts:
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Shows ``(default: X)`` once: only where the help text does not already speak of its default and X is set."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        unset = action.default is None or action.default is False or action.default == [] \
            or action.default == argparse.SUPPRESS
        if "default" in text or unset or not action.option_strings or action.nargs == 0:
            return text
        return text + " (default: %(default)s)"


def quiet_startup() -> None:
    """Initialise Warp without its banner and without its notice that no CUDA driver was found (the command line
    says once which device it uses, and why); anything else Warp writes to stderr meanwhile is passed on."""
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as caught:
        os.dup2(caught.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        rest = [line for line in caught.read().decode(errors="replace").splitlines(keepends=True)
                if "Could not find or load the NVIDIA CUDA driver" not in line]
    sys.stderr.write("".join(rest))
