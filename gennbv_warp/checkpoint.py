"""Checkpoints: atomic writes, safe loads (``weights_only=True``), run/checkpoint lookup and clear mismatch errors.

A checkpoint is rsl-rl's dict (``actor_state_dict``, ``critic_state_dict``, ``optimizer_state_dict``, ``iter``,
``infos``; with the scene curriculum also ``curriculum_state_dict``, the envs' levels) where ``infos`` is written by
the training runner and holds only plain data, so that it loads with ``torch.load(weights_only=True)``:

    {"format": 1, "task": str, "task_cfg": dict, "train_cfg": dict, "obs_shapes": {group: [dims]},
     "obs_dtypes": {group: str}, "num_actions": int, "version": str}
"""

from __future__ import annotations

import os
import pickle
import re
import tempfile
import time
import warnings
import zipfile

import torch

from gennbv_warp.devices import cuda_missing
from gennbv_warp.tasks.config import plain

FORMAT = 1
OBS_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}  # infos["obs_dtypes"]
_PARTIAL_PREFIX = ".tmp_"  # save_checkpoint's temporary files: .tmp_<name>.<random>


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be found, read or used."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint whose observations or model do not match the current configuration."""


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """Write ``state`` with ``torch.save`` atomically: a temporary file in the same folder, then ``os.replace``.

    The file gets the mode of any other output (0666 less the umask). A failed write (a full disk, say) removes the
    temporary file and raises ``CheckpointError`` naming the operating system's reason."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_PARTIAL_PREFIX + os.path.basename(path) + ".", dir=folder)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.remove(tmp)
        cause = _os_error(err)
        if cause is not None:
            raise CheckpointError(f"Could not write checkpoint {path}: {cause.strerror or cause}") from err
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _os_error(err: BaseException) -> OSError | None:
    """The first ``OSError`` with an errno in the exception chain of ``err`` (torch.save reports a full disk as a
    RuntimeError whose context holds the real reason)."""
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, OSError) and err.errno is not None:
            return err
        err = err.__cause__ or err.__context__
    return None


def remove_partial_saves(folder: str | os.PathLike, min_age_s: float = 0.0) -> list[str]:
    """Delete the temporary files that an interrupted ``save_checkpoint`` left in ``folder`` (those older than
    ``min_age_s`` seconds: a younger one may belong to a run that is writing it now). Returns the paths removed."""
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        return []
    removed, now = [], time.time()
    for name in os.listdir(folder):
        full = os.path.join(folder, name)
        if _PARTIAL_RE.match(name) and os.path.isfile(full) and now - os.path.getmtime(full) >= min_age_s:
            os.remove(full)
            removed.append(full)
    return removed


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device | None = "cpu",
                    allow_unsafe: bool = False) -> dict:
    """Load a checkpoint with ``torch.load(weights_only=True)``.

    A file that is no torch file at all (text, random bytes, a truncated archive) raises ``CheckpointError`` saying
    so. A torch file that needs arbitrary unpickling (e.g. one written by another tool) raises ``CheckpointError``
    unless ``allow_unsafe`` is set, in which case it is loaded with ``weights_only=False`` and a warning (only for
    files you trust).
    """
    path = os.fspath(path)
    if os.path.isdir(path):
        models = _models(path)
        raise CheckpointError(f"{path}: a folder without a model_<it>.pt, not a checkpoint file" if not models else
                              f"{path}: a folder, not a checkpoint file; give one of its model_<it>.pt "
                              f"(the newest: {os.path.join(path, f'model_{max(models)}.pt')})")
    if not os.path.isfile(path):
        raise CheckpointError(f"Checkpoint not found: {path}")
    if not _looks_like_torch_file(path):
        raise CheckpointError(f"{path} is not a checkpoint (not a file written by torch.save).")
    _check_map_location(path, map_location)
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if not zipfile.is_zipfile(path) or "weights_only" not in str(err):
            raise CheckpointError(f"{path} is not a checkpoint (torch.load: {_first_line(err)}).") from err
        if not allow_unsafe:
            raise CheckpointError(
                f"Checkpoint {path} holds objects that torch.load(weights_only=True) refuses ({_first_line(err)}). "
                "If you trust the file, load it with allow_unsafe=True."
            ) from err
        warnings.warn(f"Loading {path} with weights_only=False (trusted file).", stacklevel=2)
        data = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # torch reports damaged files as RuntimeError, EOFError, IndexError, ...
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(err).__name__}: {_first_line(err)}).") \
            from err
    if not isinstance(data, dict) or "actor_state_dict" not in data:
        raise CheckpointError(f"{path} is not an rsl-rl checkpoint (no 'actor_state_dict').")
    _check_state_dicts(data, path)
    return data


def _check_map_location(path: str, map_location) -> None:
    """``CheckpointError`` where ``map_location`` names a CUDA device this machine does not have (torch's own error
    would blame the file)."""
    if not isinstance(map_location, (str, torch.device)):
        return  # None, a dict or a function: torch's own mapping
    try:
        device = torch.device(map_location)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: cannot load onto device {str(map_location)!r} ({_first_line(err)})") from err
    missing = cuda_missing(device)
    if missing:
        raise CheckpointError(f"{path}: cannot load onto device {str(map_location)!r}: {missing}; use device='cpu'")


def _check_state_dicts(data: dict, path: str) -> None:
    """``CheckpointError`` naming ``path`` and the field where a model state dict is not a dict of tensors."""
    for key in ("actor_state_dict", "critic_state_dict"):
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise CheckpointError(f"{path}: damaged checkpoint: '{key}' is of type {type(value).__name__}, not a "
                                  "dict of tensors")
        if not all(isinstance(v, torch.Tensor) for v in value.values()):
            raise CheckpointError(f"{path}: damaged checkpoint: '{key}' holds values that are not tensors")


def _looks_like_torch_file(path: str) -> bool:
    """A torch.save file: a zip archive (the format since torch 1.6) or a legacy pickle (first byte 0x80)."""
    if zipfile.is_zipfile(path):
        return True
    with open(path, "rb") as f:
        return f.read(1) == b"\x80"


def _first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def policy_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Write the acting part of a training checkpoint (actor weights, iteration, infos) to ``dst`` atomically: what
    ``play.py --checkpoint`` needs, without the critic and optimizer (a quarter of the size). Returns its bytes.
    It cannot be resumed from. ``CheckpointError`` where ``dst`` would destroy an input (``check_destination``)."""
    check_destination(dst, [src])
    data = load_checkpoint(src)
    checkpoint_infos(data, os.fspath(src))
    save_checkpoint(dst, {"actor_state_dict": data["actor_state_dict"], "iter": data.get("iter", 0),
                          "infos": data["infos"]})
    return os.path.getsize(dst)


def derived_infos(infos: dict) -> dict:
    """The infos of a policy made from a trained one (a soup, a ``head_es`` fine-tune): the source's, less the
    counters of its training run (``env_steps``, ``wall_seconds``), which do not describe the new policy."""
    return {k: v for k, v in infos.items() if k not in ("env_steps", "wall_seconds")}


def soup_checkpoint(srcs, dst: str | os.PathLike) -> int:
    """Write to ``dst`` the policy whose actor weights are the mean of the actors in ``srcs`` (a uniform "model soup",
    Wortsman et al. 2022): for fine-tunes of one policy, which share its architecture and observations. The first
    source gives the infos, minus its run's ``env_steps`` / ``wall_seconds``, plus ``soup``: each source's file name
    and iteration. ``CheckpointError`` naming the source that does not fit. Returns the bytes written."""
    paths = [os.fspath(p) for p in srcs]
    if len(paths) < 2:
        raise CheckpointError(f"a soup needs at least 2 checkpoints, got {len(paths)}")
    check_destination(dst, paths)
    datas = [load_checkpoint(p) for p in paths]
    infos = [checkpoint_infos(d, p) for d, p in zip(datas, paths)]
    first = datas[0]["actor_state_dict"]
    for path, data, info in zip(paths[1:], datas[1:], infos[1:]):
        names = (path, paths[0])  # each difference: this source's value vs the first's
        problems = compatibility_problems(info, infos[0], names) \
            + _state_dict_differences(data["actor_state_dict"], first, names)
        if problems:
            raise CheckpointMismatchError(f"{path} does not fit {paths[0]} in a soup: {'; '.join(problems)}")
    soup = {}
    for key, ref in first.items():
        weights = [d["actor_state_dict"][key] for d in datas]
        soup[key] = torch.stack([w.float() for w in weights]).mean(0).to(ref.dtype) if ref.is_floating_point() \
            else ref
    out_infos = derived_infos(infos[0])
    out_infos["soup"] = [{"file": os.path.basename(p), "iter": int(d.get("iter", 0))} for p, d in zip(paths, datas)]
    save_checkpoint(dst, {"actor_state_dict": soup, "iter": int(datas[0].get("iter", 0)), "infos": out_infos})
    return os.path.getsize(dst)


def _state_dict_differences(a: dict, b: dict, names: tuple[str, str]) -> list[str]:
    """Keys, shapes and integer tensors (which a soup cannot average) that differ between actor state dicts a and b,
    each shape as ``names[0] <a's> vs names[1] <b's>``."""
    only = [(name, sorted(set(x) - set(y))) for name, x, y in ((names[0], a, b), (names[1], b, a))]
    if any(keys for _, keys in only):
        return [f"actor weights only in {name}: {keys[:4]}" for name, keys in only if keys]
    out = []
    for k in sorted(a):
        if a[k].shape != b[k].shape:
            out.append(f"{k}: {names[0]} {list(a[k].shape)} vs {names[1]} {list(b[k].shape)}")
        elif not a[k].is_floating_point() and not torch.equal(a[k], b[k]):
            out.append(f"{k}: integer values differ")
    return out


def check_destination(dst: str | os.PathLike, srcs) -> None:
    """``CheckpointError`` where writing ``dst`` would destroy an input: ``dst`` is one of ``srcs`` (the same file by
    any path or link, existing or not), or it is a training checkpoint (its critic and optimizer are what
    ``--resume`` needs, and ``policy`` / ``soup`` write policy-only files). ``UsageError`` where ``dst`` cannot be
    written (``cli.check_output_file``)."""
    from gennbv_warp.cli import check_output_file

    dst = os.fspath(dst)
    check_output_file("destination", dst)  # a folder, a path under a file, a folder that cannot be written in
    for src in map(os.fspath, srcs):
        same = os.path.samefile(dst, src) if os.path.exists(dst) and os.path.exists(src) else \
            os.path.realpath(dst) == os.path.realpath(src)
        if same:
            raise CheckpointError(f"{dst}: is the source {src}; write the result to another file")
    if os.path.isfile(dst) and _is_training_checkpoint(dst):
        raise CheckpointError(f"{dst}: is a training checkpoint (it has the critic and optimizer that --resume "
                              "needs); refusing to overwrite it with a policy-only file, write to another file")


def _is_training_checkpoint(path: str) -> bool:
    try:
        data = load_checkpoint(path)
    except CheckpointError:  # not a checkpoint at all: nothing to resume from
        return False
    return "critic_state_dict" in data or "optimizer_state_dict" in data


# Task settings whose default changed after checkpoints had been written without them: a saved task cfg that lacks
# one was trained with the old value (section, key) -> value.
LEGACY_TASK_DEFAULTS = {("actions", "mode"): "box"}  # the orbit frame came later, and later became the default
# Task settings that no longer exist and changed nothing a policy sees (section, key): dropped from a saved task cfg.
RETIRED_TASK_KEYS = {("sim", "integrate_quads")}  # a kernel choice with the same integer sums (performance.md, 13)


def checkpoint_infos(data: dict, path: str = "") -> dict:
    """The ``infos`` of a loaded checkpoint, checked for the fields this package writes; a task cfg from before a
    setting existed gets the value it was trained with (``LEGACY_TASK_DEFAULTS``), and retired settings are dropped
    (``RETIRED_TASK_KEYS``)."""
    infos = data.get("infos")
    if not isinstance(infos, dict) or "obs_shapes" not in infos or "task_cfg" not in infos:
        raise CheckpointError(
            f"Checkpoint {path} has no gennbv-warp infos (task, task_cfg, obs_shapes); it was not written by "
            "train.py of this package."
        )
    _check_infos(infos, path)
    task_cfg = {k: dict(v) if isinstance(v, dict) else v for k, v in infos["task_cfg"].items()}
    for (section, key), value in LEGACY_TASK_DEFAULTS.items():
        if isinstance(task_cfg.get(section), dict):
            task_cfg[section].setdefault(key, value)
    for section, key in RETIRED_TASK_KEYS:
        if isinstance(task_cfg.get(section), dict):
            task_cfg[section].pop(key, None)
    return {**infos, "task_cfg": task_cfg}


def _check_infos(infos: dict, path: str) -> None:
    """``CheckpointError`` naming ``path`` and the field for infos this package cannot read: a format version other
    than ``FORMAT``, a task / train cfg that is not a dict (a file without ``format`` / ``train_cfg`` passes), or
    ``obs_dtypes`` naming a dtype outside ``OBS_DTYPES``."""
    version = infos.get("format", FORMAT)
    if isinstance(version, bool) or version != FORMAT:
        raise CheckpointError(f"{path}: infos.format={version!r} is not a checkpoint format this version reads "
                              f"(format {FORMAT})")
    for key in ("task_cfg", "train_cfg"):
        if key in infos and not isinstance(infos[key], dict):
            raise CheckpointError(f"{path}: damaged checkpoint: infos.{key} is of type {type(infos[key]).__name__}, "
                                  "not a dict")
    dtypes = infos.get("obs_dtypes", {})
    unknown = {g: d for g, d in dtypes.items() if d not in OBS_DTYPES} if isinstance(dtypes, dict) else dtypes
    if unknown:  # the actor would be built for float32 inputs it was not trained on
        raise CheckpointError(f"{path}: infos.obs_dtypes {unknown!r} is not an observation dtype this version reads "
                              f"({', '.join(OBS_DTYPES)})")


def _allowed_classes() -> dict[str, type]:
    """The classes a checkpoint's model cfg may name: the project's model and rsl-rl's models and distributions,
    each under the spellings rsl-rl's ``resolve_class`` accepts for it (``Name``, ``module:Name``, ``module.Name``)."""
    import rsl_rl.models
    import rsl_rl.modules.distribution as distributions

    from gennbv_warp.policies.model import MultiSourceModel

    classes = [(MultiSourceModel, ["gennbv_warp.policies.model"])]
    classes += [(getattr(rsl_rl.models, n), ["rsl_rl.models"]) for n in rsl_rl.models.__all__]
    classes += [(c, ["rsl_rl.modules"]) for c in vars(distributions).values()
                if isinstance(c, type) and issubclass(c, distributions.Distribution)
                and c is not distributions.Distribution and c.__module__ == distributions.__name__]
    allowed = {}
    for cls, packages in classes:
        for module in {cls.__module__, *packages}:
            allowed.update({f"{module}:{cls.__name__}": cls, f"{module}.{cls.__name__}": cls})
        if cls.__module__.startswith("rsl_rl."):
            allowed[cls.__name__] = cls
    return allowed


def resolve_model_cfg(cfg: dict, path: str = "") -> tuple[type, dict]:
    """(class, keyword arguments) of a model cfg read from a checkpoint, without importing anything it names.

    Every ``class_name`` in it (the model's, its distribution's) must be one of ``_allowed_classes()`` and is replaced
    by that class, so that rsl-rl resolves nothing from the file's strings. Anything else raises ``CheckpointError``
    naming the file: a checkpoint is data and must not choose the code that runs."""

    def resolve(value, where):
        if isinstance(value, dict):
            out = {k: resolve(v, f"{where}.{k}") for k, v in value.items()}
            if "class_name" in out:
                name = value["class_name"]
                if not isinstance(name, str) or name not in allowed:
                    raise CheckpointError(
                        f"Checkpoint {path} names the class {name!r} at {where}.class_name, which is not one of the "
                        "models this package builds; refusing to load it.")
                out["class_name"] = allowed[name]
            return out
        if isinstance(value, list):
            return [resolve(v, where) for v in value]
        return value

    allowed = _allowed_classes()
    if not isinstance(cfg, dict) or "class_name" not in cfg:
        raise CheckpointError(f"Checkpoint {path} has no model class in its train_cfg.")
    resolved = resolve(cfg, "train_cfg.actor")
    return resolved.pop("class_name"), resolved


_MODEL_KEYS = ("class_name", "hidden_dims", "activation", "embed_dim", "grid_channels", "frame_channels",
               "pose_hidden_dims", "grid_kernels", "frame_kernels", "bounded_mean")
# for checkpoints written before these keys
_MODEL_DEFAULTS = {"grid_kernels": [3, 3], "frame_kernels": [8, 4], "bounded_mean": False}

# Which task cfg fields make each observation group's shape, for the hints of a mismatch error.
_SHAPE_HINTS = {
    "grid": "sim.grid_res, observations.use_grid / grid_states",
    "frames": "sim.num_frames, sim.obs_res, observations.use_frames",
    "poses": "observations.pose_history (default env.max_episode_length + 1), observations.use_poses",
}


def compatibility_problems(saved: dict, current: dict, names: tuple[str, str] = ("checkpoint", "now")) -> list[str]:
    """Differences between two infos dicts that make a checkpoint unusable: observation groups and shapes, the
    number of actions, the action frame, and the actor/critic architecture. Returns human-readable lines (empty:
    compatible), each value labelled: ``names[0] <saved's> vs names[1] <current's>``."""
    problems, (s_name, c_name) = [], names
    s_shapes, c_shapes = saved.get("obs_shapes", {}), current.get("obs_shapes", {})
    if set(s_shapes) != set(c_shapes):
        problems.append(f"observation groups: {s_name} {sorted(s_shapes)} vs {c_name} {sorted(c_shapes)} "
                        "(observations.use_grid / use_frames / use_poses)")
    for g in sorted(set(s_shapes) & set(c_shapes)):
        if list(s_shapes[g]) != list(c_shapes[g]):
            problems.append(f"observation '{g}' shape: {s_name} {list(s_shapes[g])} vs {c_name} "
                            f"{list(c_shapes[g])} (set by {_SHAPE_HINTS.get(g, 'the task cfg')})")
    if saved.get("num_actions") != current.get("num_actions"):
        problems.append(f"num_actions: {s_name} {saved.get('num_actions')} vs {c_name} {current.get('num_actions')}")
    s_frame, c_frame = (info.get("task_cfg", {}).get("actions", {}).get("mode") for info in (saved, current))
    if s_frame and c_frame and s_frame != c_frame:  # the same actions would mean other poses
        problems.append(f"actions.mode: {s_name} {s_frame!r} vs {c_name} {c_frame!r} (--set actions.mode={s_frame})")
    for part in ("actor", "critic"):
        s_cfg = saved.get("train_cfg", {}).get(part, {})
        c_cfg = current.get("train_cfg", {}).get(part, {})
        for key in _MODEL_KEYS:
            s_val, c_val = (plain(cfg.get(key, _MODEL_DEFAULTS.get(key))) for cfg in (s_cfg, c_cfg))
            if s_val != c_val:
                problems.append(f"{part}.{key}: {s_name} {s_val!r} vs {c_name} {c_val!r}")
    return problems


def check_compatible(saved: dict, current: dict, path: str = "") -> None:
    """Raise ``CheckpointMismatchError`` listing every difference found by ``compatibility_problems``, in one line."""
    problems = compatibility_problems(saved, current)
    if problems:
        raise CheckpointMismatchError(
            f"Checkpoint {path} does not match the current configuration: {'; '.join(problems)}. Use the settings the "
            "checkpoint was trained with (its run folder has config.yaml), or start a new run.")


def check_state_dict(module: torch.nn.Module, state_dict: dict, what: str, path: str = "") -> None:
    """Raise ``CheckpointMismatchError`` naming the missing / unexpected / misshapen keys if ``state_dict`` does not
    load strictly into ``module``."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = [f"{k}: checkpoint {list(state_dict[k].shape)} vs model {list(own[k].shape)}"
              for k in sorted(set(own) & set(state_dict)) if tuple(own[k].shape) != tuple(state_dict[k].shape)]
    if missing or unexpected or shapes:
        lines = ([f"missing: {', '.join(missing[:8])}{' ...' if len(missing) > 8 else ''}"] if missing else []) + (
            [f"unexpected: {', '.join(unexpected[:8])}{' ...' if len(unexpected) > 8 else ''}"] if unexpected else []
        ) + shapes[:8]
        raise CheckpointMismatchError(f"The {what} weights in {path} do not fit the model:\n  - "
                                      + "\n  - ".join(lines))


GRID_STATE_CHANNELS = 3  # the grid channels observations.grid_states adds (unknown / free / occupied)
_GRID_CONV = "cnns.grid.conv.0.weight"  # the first grid conv of MultiSourceModel: [out, C, k, k, k]


def with_grid_states(data: dict, current: dict) -> dict:
    """``data``, a checkpoint whose actor was trained without ``observations.grid_states``, as the actor of a run
    that observes them (``current``: that run's infos): its first grid conv gets zero weights for the three state
    channels, so it acts exactly as it did (a fine-tune's start, ``train.py --init_from``). Any other checkpoint is
    returned as it is."""
    infos = data.get("infos") or {}
    saved, now = (i.get("obs_shapes", {}).get("grid") for i in (infos, current))
    weight = (data.get("actor_state_dict") or {}).get(_GRID_CONV)
    if saved is None or now is None or weight is None or weight.shape[1] != saved[0]:
        return data
    if list(now) != [saved[0] + GRID_STATE_CHANNELS, *saved[1:]]:
        return data
    infos = {**infos, "obs_shapes": {**infos["obs_shapes"], "grid": list(now)}}
    if isinstance(infos.get("task_cfg"), dict):
        task_cfg = infos["task_cfg"]
        infos["task_cfg"] = {**task_cfg, "observations": {**task_cfg.get("observations", {}), "grid_states": True}}
    actor = dict(data["actor_state_dict"])
    actor[_GRID_CONV] = torch.cat([weight, weight.new_zeros(weight.shape[0], GRID_STATE_CHANNELS,
                                                            *weight.shape[2:])], dim=1)
    return {**data, "actor_state_dict": actor, "infos": infos}


MODEL_FILE_RE = re.compile(r"^model_(\d+)\.pt$")
_PARTIAL_RE = re.compile(r"^" + re.escape(_PARTIAL_PREFIX) + r"model_\d+\.pt\.")


def find_checkpoint(log_root: str, experiment: str, load_run: str | int = -1, checkpoint: int | str = -1) -> str:
    """legged_gym's lookup: ``<log_root>/<experiment>/<load_run>/model_<checkpoint>.pt``.

    ``load_run = -1`` takes the newest run folder (names start with the date, so they sort by time) that holds a
    model; a path to a folder or a ``.pt`` file is used as is. ``checkpoint = -1`` takes the highest iteration.
    """
    load_run, checkpoint = str(load_run), int(checkpoint)
    if load_run.endswith(".pt"):
        if not os.path.isfile(load_run):
            raise CheckpointError(f"Checkpoint not found: {load_run}")
        return load_run
    root = os.path.join(log_root, experiment)
    if os.path.isdir(load_run):
        run_dir = load_run
    elif load_run == "-1":
        runs = sorted(d for d in os.listdir(root) if _models(os.path.join(root, d))) if os.path.isdir(root) else []
        if not runs:
            raise CheckpointError(f"No run with a model_<it>.pt under {root} to resume from.")
        run_dir = os.path.join(root, runs[-1])
    else:
        run_dir = os.path.join(root, load_run)
        if not os.path.isdir(run_dir):
            runs = sorted(os.listdir(root)) if os.path.isdir(root) else []
            named = [d for d in runs if d.endswith(f"_{load_run}")]  # the folder is <date>_<run_name>
            hint = f"; did you mean {named[-1]}?" if named else \
                (f"; runs there: {', '.join(runs[-5:])}" if runs else "; that experiment has no runs")
            raise CheckpointError(f"Run folder not found: {run_dir}{hint}")
    models = _models(run_dir)
    if not models:
        raise CheckpointError(f"No model_<it>.pt in {run_dir}.")
    it = max(models) if checkpoint == -1 else checkpoint
    if it not in models:
        raise CheckpointError(f"No model_{it}.pt in {run_dir} (available: {sorted(models)}).")
    return os.path.join(run_dir, f"model_{it}.pt")


def newest_checkpoint(run_dir: str) -> str:
    """The ``model_<it>.pt`` of ``run_dir`` with the most iterations (``CheckpointError`` if it has none)."""
    return find_checkpoint("", "", run_dir, -1)


def _models(run_dir: str) -> set[int]:
    if not os.path.isdir(run_dir):
        return set()
    return {int(m.group(1)) for m in map(MODEL_FILE_RE.match, os.listdir(run_dir)) if m}


def main(argv: list[str] | None = None) -> int:
    """``python -m gennbv_warp.checkpoint policy SRC DST``: write the policy-only checkpoint of SRC to DST;
    ``python -m gennbv_warp.checkpoint soup DST SRC SRC [...]``: the policy whose actor is the mean of the SRCs'."""
    from gennbv_warp.cli import run_cli

    return run_cli(_main, "python -m gennbv_warp.checkpoint", argv)


def _main(argv: list[str] | None) -> None:
    """``main``'s work; the project's errors are raised (``run_cli`` prints them as one line, exit code 2)."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m gennbv_warp.checkpoint", description=main.__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    pol = sub.add_parser("policy", help="keep only what acting needs (actor, iteration, infos)")
    pol.add_argument("src")
    pol.add_argument("dst")
    soup = sub.add_parser("soup", help="average the actor weights of fine-tunes of one policy (a model soup)")
    soup.add_argument("dst")
    soup.add_argument("srcs", nargs="+", metavar="src")
    args = parser.parse_args(argv)
    if args.command == "soup":
        size = soup_checkpoint(args.srcs, args.dst)
    else:
        size = policy_checkpoint(args.src, args.dst)
    print(f"wrote {args.dst} ({size / 1e6:.1f} MB)")


if __name__ == "__main__":  # run the package's main: its errors are the classes run_cli catches, not __main__'s
    from gennbv_warp.checkpoint import main as package_main

    raise SystemExit(package_main())
