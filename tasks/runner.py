"""rsl-rl glue: ``NBVOnPolicyRunner``, a small documented subclass of rsl-rl 5.5's ``OnPolicyRunner``.

What it changes, and why (nothing in rsl-rl is patched):
- ``save``: atomic (temp file + rename) via ``gennbv_warp.checkpoint``, with ``infos`` holding the task name, the task
  and train cfgs and the observation shapes (plain data, so the file loads with ``weights_only=True``); the file is
  named after the iterations done (rsl-rl names it after the last iteration's 0-based index).
- Snapshots: after every ``save_interval`` iterations done (``model_50.pt``, ``model_100.pt``, ...) and after the last.
  rsl-rl saves where the 0-based index is a multiple (after 1, 51, 101 iterations done), so its periodic saves are
  switched off and the logger's per-iteration hook writes them.
- ``load``: ``weights_only=True``; a policy-only file is refused with a pointer to ``--init_from``; a checkpoint
  whose observations or model differ from the current ones raises ``CheckpointMismatchError`` listing the
  differences. It loads the actor, critic and optimizer (and the adaptive
  learning rate) and continues the iteration count at the saved iteration + 1 (rsl-rl's own ``load`` would repeat
  the saved iteration number). The scene curriculum's levels are saved and restored too: in a multi-GPU run every
  rank's, gathered each iteration (``_gather_levels``), and each rank of a resume with the same world size takes
  its own back (``rank_levels``).
- ``load_actor`` + ``set_critic_warmup``: fine-tuning from an actor alone (``train.py --init_from``); during the
  warm-up the runner calls PPO's own update with the actor's parameters set to ``requires_grad=False``.
- ``_configure_multi_gpu``: on CUDA it is rsl-rl's (NCCL, ``device == cuda:<LOCAL_RANK>``). rsl-rl hard-codes NCCL and
  ``torch.cuda.set_device``, so CPU processes (torchrun with ``--device cpu``) would be refused; here they get the
  same rank / world-size setup over the gloo backend. PPO's gradient all-reduce, parameter broadcast and KL/lr sync
  are plain ``torch.distributed`` calls and work over gloo unchanged.
- The logger: rsl-rl's (TensorBoard / W&B writers, the same scalars), plus one compact line per iteration with
  env-steps/s, mean final coverage, mean episode AUC, mean episode reward, collisions per episode and an ETA. rsl-rl's
  long per-iteration block is printed too when ``verbose_log`` is set; its git notices are not.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import signal
import statistics
import threading
import time

import torch
from rsl_rl.runners import OnPolicyRunner
from rsl_rl.utils.logger import Logger
from tqdm import tqdm

import gennbv_warp
from gennbv_warp.checkpoint import (
    FORMAT,
    MODEL_FILE_RE,
    CheckpointError,
    check_compatible,
    check_state_dict,
    checkpoint_infos,
    load_checkpoint,
    plain,
    save_checkpoint,
    with_grid_states,
)

from .config import cfg_to_dict

CURRICULUM_KEY = "curriculum_state_dict"  # a training checkpoint's curriculum levels (``SceneCurriculum.state_dict``)


class TimeBudgetReached(Exception):
    """Raised after the iteration during which the wall-clock budget (``train.py --max_minutes``) ran out, or during
    which Ctrl-C was pressed (``NBVLogger.interrupted``); the runner saves that iteration and stops."""


def rank_levels(state: dict, rank: int, world_size: int, num_envs: int) -> dict:
    """The curriculum state for ``rank``: its own slice of levels saved by a run of the same world size and env
    count (``NBVOnPolicyRunner._curriculum_state``); otherwise the state as saved (``SceneCurriculum.load_state_dict``
    then gives each env the level of a random saved env)."""
    levels = state["levels"]
    if int(state.get("world_size", 1)) == world_size > 1 and len(levels) == world_size * num_envs:
        return {**state, "levels": levels[rank * num_envs:(rank + 1) * num_envs]}
    return state


class NBVLogger(Logger):
    """rsl-rl's logger with one compact line per iteration (rank 0, when a log folder is set), and the wall-clock
    budget check (every rank, so that all ranks stop after the same iteration)."""

    verbose: bool = False
    deadline: float | None = None  # time.monotonic() after which training stops
    interrupted: bool = False  # Ctrl-C was pressed: stop after this iteration (``NBVOnPolicyRunner.learn``)
    after_iteration = None  # called with the iteration's index after its line (the runner's snapshots)
    _spent: tuple[float, int] = (0.0, 0)  # seconds and iterations of this run so far (for the ETA)

    def _budget_spent(self) -> bool:
        """The time budget is spent or Ctrl-C was pressed, on any rank."""
        if self.deadline is None and self.gpu_world_size <= 1:
            return self.interrupted
        late = self.deadline is not None and time.monotonic() >= self.deadline
        spent = torch.tensor([float(late or self.interrupted)], device=self.device)
        if self.gpu_world_size > 1:
            torch.distributed.all_reduce(spent, op=torch.distributed.ReduceOp.MAX)
        return bool(spent.item())

    def log(self, it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
            rnd_weight, print_minimal=False, width=80, pad=40) -> None:
        self._log_line(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                       rnd_weight, print_minimal, width, pad)
        if self.after_iteration is not None:
            self.after_iteration(it)
        if self._budget_spent():
            raise TimeBudgetReached(it)

    def _log_line(self, it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                  rnd_weight, print_minimal, width, pad) -> None:
        if self.writer is None:
            return
        means = {k: self.extras_mean(k) for k in ("Episode/coverage", "Episode/auc", "Episode/collisions")}
        steps = self.cfg["num_steps_per_env"] * self.num_envs * self.gpu_world_size
        fps = steps / max(collect_time + learn_time, 1e-9)
        reward = statistics.mean(self.rewbuffer) if len(self.rewbuffer) else math.nan
        if math.isnan(means["Episode/coverage"]):  # no episode ended yet (the first iterations of a resumed run)
            episodes = "no episode ended yet"
        else:
            episodes = (f"coverage {means['Episode/coverage']:.3f} | AUC {means['Episode/auc']:.3f} | reward "
                        f"{reward:.2f} | collisions/ep {means['Episode/collisions']:.2f}")
        seconds, done = self._spent[0] + collect_time + learn_time, self._spent[1] + 1
        self._spent = (seconds, done)
        eta = tqdm.format_interval(seconds / done * max(total_it - it - 1, 0))
        teacher = f" | teacher {loss_dict['teacher']:.4f}" if "teacher" in loss_dict else ""  # TeacherPPO's loss
        if self.verbose:
            super().log(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                        rnd_weight, print_minimal, width, pad)
        else:
            with contextlib.redirect_stdout(io.StringIO()):
                super().log(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                            rnd_weight, print_minimal, width, pad)
        print(
            f"[it {it + 1}/{total_it}] {fps:,.0f} env-steps/s | {episodes}{teacher}"
            f" | lr {learning_rate:.1e} | {collect_time + learn_time:.2f} s (collect {collect_time:.2f}, learn "
            f"{learn_time:.2f}) | ETA {eta}",
            flush=True,
        )

    def _store_code_state(self) -> list[str]:
        """rsl-rl's git diff of each registered repository that is a git checkout, into the run folder's ``git/``,
        without its console notices (an installed package is skipped, where rsl-rl would print that it is no
        repository)."""
        self.git_status_repos = [p for p in self.git_status_repos if _in_git_checkout(p)]
        with contextlib.redirect_stdout(io.StringIO()):  # "Storing git diff ...": the run folder's git/ holds it
            return super()._store_code_state()

    def extras_mean(self, key: str) -> float:
        """Mean of ``key`` over every value logged during this iteration (NaN when no episode ended)."""
        values = [torch.as_tensor(e[key], dtype=torch.float32).flatten().cpu() for e in self.ep_extras if key in e]
        values = torch.cat(values) if values else torch.zeros(0)
        return float(values.mean()) if values.numel() else math.nan


@contextlib.contextmanager
def stop_on_first_interrupt(logger: NBVLogger):
    """While inside: the first SIGINT (Ctrl-C) sets ``logger.interrupted`` and says so, and the iteration in progress
    finishes; the next one raises KeyboardInterrupt as usual. Outside the main thread nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def first(signum, frame):
        logger.interrupted = True
        signal.signal(signal.SIGINT, signal.default_int_handler)
        print("\nCtrl-C: stopping after this iteration and saving it (Ctrl-C again to quit at once, unsaved).",
              flush=True)

    previous = signal.signal(signal.SIGINT, first)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class NBVOnPolicyRunner(OnPolicyRunner):
    """``OnPolicyRunner`` with atomic/safe checkpoints, the gloo CPU multi-process path and the compact log line."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None = None, device: str = "cpu", task_name: str = "",
                 verbose_log: bool = False) -> None:
        super().__init__(env, train_cfg, log_dir, device)
        self.task_name = task_name
        self.logger = NBVLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
        )
        self.logger.verbose = verbose_log
        self.last_saved: str | None = None  # the newest checkpoint written by this runner
        # snapshots by iterations done (``_snapshot``); rsl-rl's own periodic save then fires at index 0 only
        self.save_every = int(self.cfg["save_interval"])
        self.cfg["save_interval"] = 2**62
        self._last_index = -1  # rsl-rl's index of the run's last iteration (set by ``learn``)
        self.logger.after_iteration = self._snapshot
        self.started = time.monotonic()  # train.py sets its own start; a checkpoint records the seconds since then
        self.seconds_before = 0.0  # training seconds of the run this one resumes (``load``)

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """rsl-rl's loop; when the logger's wall-clock budget runs out, or after a first Ctrl-C, it stops after that
        iteration and saves it (a second Ctrl-C stops at once, saving nothing)."""
        self._last_index = self.current_learning_iteration + num_learning_iterations - 1
        with stop_on_first_interrupt(self.logger):
            try:
                super().learn(num_learning_iterations, init_at_random_ep_len)
            except TimeBudgetReached:
                self._last_index = self.current_learning_iteration  # the run ends after this iteration
                if self.logger.writer is not None:
                    self.save(os.path.join(self.logger.log_dir, "model_0.pt"))  # named by save()
                    self.logger.stop_logging_writer()
                    why = "interrupted (Ctrl-C)" if self.logger.interrupted else "the time budget is spent"
                    print(f"Stopped after iteration {self.current_learning_iteration + 1}: {why}.", flush=True)

    def _snapshot(self, it: int) -> None:
        """After iteration ``it`` (0-based): a snapshot when ``save_interval`` divides the iterations done."""
        self._gather_levels()
        if self.logger.writer is not None and (it + 1) % self.save_every == 0:
            self.save(os.path.join(self.logger.log_dir, f"model_{it + 1}.pt"))

    def _gather_levels(self) -> None:
        """Every rank's curriculum levels, in rank order, for rank 0's saves: a collective, so every rank calls it
        after every iteration (before the budget check, so the last iteration's levels are the ones saved)."""
        curriculum = getattr(self.env, "curriculum", None)
        if curriculum is None or self.gpu_world_size <= 1:
            return
        parts = [torch.empty_like(curriculum.levels) for _ in range(self.gpu_world_size)]
        torch.distributed.all_gather(parts, curriculum.levels)
        self._all_levels = torch.cat(parts)

    def _curriculum_state(self) -> dict:
        """What a checkpoint keeps of the curriculum: this process's levels, or every rank's (``world_size``)."""
        gathered = getattr(self, "_all_levels", None)
        if gathered is None:
            return self.env.curriculum.state_dict()
        return {"levels": gathered.cpu(), "world_size": self.gpu_world_size}

    # --- checkpoints -------------------------------------------------------------------------------------------------
    def checkpoint_infos(self) -> dict:
        """What a checkpoint records besides the weights (plain data only)."""
        obs = self.env.get_observations()
        return {
            "format": FORMAT,
            "task": self.task_name,
            "task_cfg": cfg_to_dict(self.env.cfg),
            "train_cfg": {**plain(copy.deepcopy(self.cfg)), "save_interval": self.save_every},
            "obs_shapes": {k: list(obs[k].shape[1:]) for k in self.env.obs_groups},
            "obs_dtypes": {k: str(obs[k].dtype).replace("torch.", "") for k in self.env.obs_groups},
            "num_actions": int(self.env.num_actions),
            "version": gennbv_warp.__version__,
        }

    def save(self, path: str, infos: dict | None = None) -> None:
        """Write the checkpoint atomically. rsl-rl passes ``model_<index of the last iteration>.pt``; the file is named
        after the iterations done instead (``model_50.pt`` after the line ``[it 50/50]``), its ``iter`` stays rsl-rl's
        index (``iterations done - 1``)."""
        name = os.path.basename(path)
        it = self.current_learning_iteration
        if name == f"model_{it}.pt" and it < self._last_index:
            return  # rsl-rl's periodic save (at index 0) before the last iteration: ``_snapshot`` writes snapshots
        if MODEL_FILE_RE.match(name):
            path = os.path.join(os.path.dirname(path), f"model_{it + 1}.pt")
            if path == self.last_saved:
                return  # the final save of an iteration that was just snapshotted
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = {**self.checkpoint_infos(), **self._progress(), **(infos or {})}
        if getattr(self.env, "curriculum", None) is not None:
            saved[CURRICULUM_KEY] = self._curriculum_state()
        save_checkpoint(path, saved)
        self.last_saved = path
        self.logger.save_model(path, self.current_learning_iteration)

    def _progress(self) -> dict:
        """How far the run is at a save: env-steps and wall-clock seconds since ``train.py`` started (scene loading
        included; a resumed run adds the seconds of the checkpoint it resumed)."""
        steps = self.cfg["num_steps_per_env"] * self.env.num_envs * self.gpu_world_size
        return {"env_steps": int((self.current_learning_iteration + 1) * steps),
                "wall_seconds": float(self.seconds_before + time.monotonic() - self.started)}

    def load_actor(self, path: str) -> dict:
        """Start from the actor weights of ``path`` (a training or a policy-only checkpoint), for fine-tuning: the
        critic, the optimizer and the iteration count stay fresh. Raises ``CheckpointMismatchError`` if the
        observations or the model differ, except an actor without ``observations.grid_states``, which starts a run with
        them acting as it did (``checkpoint.with_grid_states``). Returns the checkpoint's infos."""
        data = with_grid_states(load_checkpoint(path, map_location=self.device), self.checkpoint_infos())
        data, infos = self._read_compatible(path, data=data)
        self.alg.get_policy().load_state_dict(data["actor_state_dict"])
        return infos

    def set_critic_warmup(self, iterations: int) -> None:
        """Let the next ``iterations`` PPO updates train the critic alone (every actor weight, the action std and
        shared encoders included, stays frozen), so that a loaded actor meets a fitted value function."""
        self._warmup_left = int(iterations)
        if self._warmup_left > 0 and not hasattr(self, "_ppo_update"):
            self._ppo_update = self.alg.update
            self.alg.update = self._update

    def _update(self) -> dict:
        if self._warmup_left <= 0:
            return self._ppo_update()
        frozen = [p for p in self.alg.get_policy().parameters() if p.requires_grad]
        for p in frozen:
            p.requires_grad_(False)
        try:
            return self._ppo_update()
        finally:
            for p in frozen:
                p.requires_grad_(True)
            self._warmup_left -= 1

    def _read_compatible(self, path: str, map_location=None, data: dict | None = None) -> tuple[dict, dict]:
        """The checkpoint at ``path`` (``data`` if already loaded) and its infos, once its observations, model and
        actor weights are known to match this runner's (``CheckpointMismatchError`` otherwise)."""
        if data is None:
            data = load_checkpoint(path, map_location=map_location)
        infos = checkpoint_infos(data, path)
        check_compatible(infos, self.checkpoint_infos(), path)
        check_state_dict(self.alg.get_policy(), data["actor_state_dict"], "actor", path)
        return data, infos

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None):
        data = load_checkpoint(path, map_location=map_location or self.device)
        if "critic_state_dict" not in data or "optimizer_state_dict" not in data:
            raise CheckpointError(f"{path} is a policy-only checkpoint (actor weights, no critic or optimizer): it can "
                                  "seed a new run with --init_from, but --resume needs a training checkpoint.")
        data, infos = self._read_compatible(path, data=data)
        check_state_dict(self._raw_critic(), data["critic_state_dict"], "critic", path)
        try:
            load_iteration = self.alg.load(data, load_cfg, strict)
        except (RuntimeError, ValueError, KeyError) as err:
            raise CheckpointError(f"Could not restore the training state from {path}: {err}") from err
        if load_iteration:
            self.current_learning_iteration = int(data["iter"]) + 1
        self.seconds_before = float(infos.get("wall_seconds", 0.0))
        self._configured_learning_rate()
        self._load_curriculum(data)
        return infos

    def _load_curriculum(self, data: dict) -> None:
        """Restore the saved curriculum levels and redraw every env's scene from its level. A checkpoint without
        them (older, or trained without the curriculum) leaves the start levels."""
        curriculum = getattr(self.env, "curriculum", None)
        if curriculum is None or CURRICULUM_KEY not in data:
            return
        try:
            curriculum.load_state_dict(rank_levels(data[CURRICULUM_KEY], self.gpu_global_rank, self.gpu_world_size,
                                                   len(curriculum.levels)))
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise CheckpointError(f"Could not restore the curriculum levels from the checkpoint: {err}") from err
        self.env.reset()

    def _configured_learning_rate(self) -> None:
        """With the fixed schedule the run's ``algorithm.learning_rate`` holds after a load: rsl-rl's load restores
        the optimizer's saved rate, so a resumed run would ignore ``--set algorithm.learning_rate``. The adaptive
        schedule keeps the saved rate, where its adaptation had brought it."""
        alg_cfg = self.cfg["algorithm"]
        if alg_cfg.get("schedule", "fixed") != "fixed":
            return
        self.alg.learning_rate = float(alg_cfg["learning_rate"])
        for group in self.alg.optimizer.param_groups:
            group["lr"] = self.alg.learning_rate

    def _raw_critic(self) -> torch.nn.Module:
        """PPO's critic without its torch.compile wrapper: rsl-rl 5.5's private ``PPO._raw_critic`` (whose
        ``state_dict`` keys the checkpoint holds); tests/test_train.py fails loudly if rsl-rl renames it."""
        critic = getattr(self.alg, "_raw_critic", None)
        if critic is None:
            raise RuntimeError("rsl-rl's PPO has no _raw_critic: this rsl-rl version is not supported (see "
                               "pyproject.toml).")
        return critic

    # --- multi-process -----------------------------------------------------------------------------------------------
    def _configure_multi_gpu(self) -> None:
        world_size = int(os.getenv("WORLD_SIZE", "1"))
        if world_size <= 1 or torch.device(self.device).type == "cuda":
            super()._configure_multi_gpu()
            return
        # CPU processes: rsl-rl's rank bookkeeping over gloo (its own version requires cuda:<LOCAL_RANK> and NCCL).
        self.gpu_world_size = world_size
        self.is_distributed = True
        self.gpu_local_rank = int(os.getenv("LOCAL_RANK", "0"))
        self.gpu_global_rank = int(os.getenv("RANK", "0"))
        self.cfg["multi_gpu"] = {
            "global_rank": self.gpu_global_rank,
            "local_rank": self.gpu_local_rank,
            "world_size": self.gpu_world_size,
        }
        if not torch.distributed.is_initialized():
            torch.distributed.init_process_group(backend="gloo", rank=self.gpu_global_rank, world_size=world_size)


def _in_git_checkout(path: str) -> bool:
    folder = os.path.dirname(os.path.abspath(path))
    while True:
        if os.path.exists(os.path.join(folder, ".git")):
            return True
        parent = os.path.dirname(folder)
        if parent == folder:
            return False
        folder = parent
