"""A ground-truth teacher near the student: one-step labels for the actor's mean, and the PPO loss that imitates them.

The one-step oracle over the policy's own moves (``play.py --policy greedy_orbit``) beats the trained policy on every
test family, and choosing by the ground truth among a few samples around the policy's action already closes most of
that gap on the 0 A.D. buildings (docs/training.md, "Ninth session"). PPO learns from one sampled action a state;
the teacher scores K alternatives of the same state, which is a low-variance, one-step view of which way is better.

- ``OneStepTeacher`` (the task's, ``teacher.envs`` > 0, training only): every step, for the first ``envs`` envs, the
  executed action and ``candidates - 1`` Gaussian perturbations of it (``sigma``, action units) are flown in a
  second simulator (``policies.greedy.scorer_simulator``, ``res`` pixels) from a copy of the env's state; the
  candidate with the largest coverage (CR) gain is the label (ties: the executed action; a colliding move scores
  -1, and a state whose candidates all collide gets no label). The label, a valid flag, the label's gain over the
  executed action's (at least 0) and the label minus the executed action go into the observation TensorDict of the
  state the action was taken in (group ``teacher`` [N, TEACHER_COLUMNS], which no encoder reads), so rsl-rl's
  rollout storage keeps each label beside its state.
- ``TeacherPPO`` (``algorithm.teacher_coef`` > 0): rsl-rl's PPO plus ``teacher_coef`` x the weighted mean squared
  error between the actor's mean and a goal over the labelled samples of each mini-batch. ``teacher_target``:
  "label", the goal is the label; "shift", the goal is the mean the action was sampled from moved by the label minus
  the executed action, so the policy's own sampling noise is not imitated (a state whose executed action was the
  best asks for no change). ``teacher_weight``: "flag", every labelled state alike; "gain", each by its label's gain
  over the executed action (clipped at 0 below), so near-ties, where the label is a coin toss, weigh little.
"""

from __future__ import annotations

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.modules.distribution import GaussianDistribution

from gennbv_warp.policies.greedy import one_step_gain, scorer_simulator

from .config import TEACHER_TARGETS, TEACHER_WEIGHTS

TEACHER_GROUP = "teacher"  # the observation group of the labels: [N, TEACHER_COLUMNS]
# the group's columns: the label (5 action units), the valid flag, the label's gain over the executed action's, and
# the label minus the executed action (5)
LABEL, FLAG, GAIN, SHIFT = slice(0, 5), 5, 6, slice(7, 12)
TEACHER_COLUMNS = 12


class OneStepTeacher:
    """Labels the first ``cfg.envs`` envs' states with the best of ``cfg.candidates`` actions around the executed
    one (module docstring). ``task`` is an ``NBVTask``; ``cfg`` its ``TeacherCfg``."""

    def __init__(self, task, cfg) -> None:
        sim = task.sim
        self.task, self.sigma = task, float(cfg.sigma)
        self.m, self.k = min(int(cfg.envs), sim.num_envs), int(cfg.candidates)
        if self.k < 2 or self.sigma <= 0.0:
            raise ValueError(f"teacher.candidates must be >= 2 and teacher.sigma > 0, got {cfg.candidates}, "
                             f"{cfg.sigma}")
        dev = sim.poses.device
        self.scorer = scorer_simulator(sim, self.m * self.k, int(cfg.res))
        self.src = torch.arange(self.m, device=dev).repeat_interleave(self.k)
        self.rows = torch.arange(self.m, device=dev)
        self.candidates = torch.zeros(self.m, self.k, 5, device=dev)
        self.noise = torch.zeros(self.m, self.k - 1, 5, device=dev)
        self.generator = torch.Generator(device=dev)
        self.generator.manual_seed(int(task.cfg.env.seed) + 1)

    @torch.no_grad()
    def label(self, actions: torch.Tensor, out: torch.Tensor) -> None:
        """Write into ``out`` [N, TEACHER_COLUMNS] each labelled env's row (module docstring) for its current state
        (``actions`` [N, 5] the ones it is about to fly, sanitized); the other rows keep the buffer's zeros. Call
        before the simulator's step."""
        m, a = self.m, self.candidates
        a.copy_(actions[:m, None].expand_as(a))
        torch.randn(self.noise.shape, generator=self.generator, device=a.device, out=self.noise)
        a[:, 1:].add_(self.noise, alpha=self.sigma).clamp_(-1.0, 1.0)
        flat = a.view(m * self.k, 5)
        current = self.task.sim.poses[self.src]
        poses = self.task.actions_to_poses(flat, env_ids=self.src)
        gain = one_step_gain(self.scorer, self.task, self.src, current, poses).view(m, self.k)
        top, best = gain.max(1)
        out[:m, LABEL] = a[self.rows, best]
        out[:m, FLAG] = (top > -1.0).float()  # every candidate collides: no label (it would teach a rejected move)
        out[:m, GAIN] = (top - gain[:, 0].clamp(min=0.0)).clamp(min=0.0)
        out[:m, SHIFT] = out[:m, LABEL] - a[:, 0]


class TeacherImitation:
    """The imitation term, in the slot rsl-rl's PPO keeps for its symmetry extension: ``PPO.update`` adds
    ``mirror_loss_coeff x compute_loss(...)`` to each mini-batch's loss when ``use_mirror_loss`` is set and calls
    ``augment_batch`` first, so the update runs unchanged with this term in it."""

    use_data_augmentation = False
    use_mirror_loss = True

    def __init__(self, coef: float, target: str = "label", weight: str = "flag") -> None:
        if target not in TEACHER_TARGETS or weight not in TEACHER_WEIGHTS:
            raise ValueError(f"algorithm.teacher_target={target!r} and teacher_weight={weight!r}: the target must be "
                             f"one of {TEACHER_TARGETS}, the weight one of {TEACHER_WEIGHTS}")
        self.mirror_loss_coeff = float(coef)
        self.target, self.weight = target, weight

    def augment_batch(self, batch, original_batch_size: int) -> None:
        """No augmentation."""

    def compute_loss(self, actor, batch, original_batch_size: int) -> torch.Tensor:
        """Weighted mean over the labelled samples of the squared error between the actor's mean (of the mini-batch's
        forward pass, which ``PPO.update`` has just run) and the goal (module docstring), averaged over the 5 action
        dimensions; 0 for a mini-batch of zero weight."""
        row = batch.observations[TEACHER_GROUP].float()
        if self.target == "label":
            goal = row[:, LABEL]
        else:  # the old mean: the Gaussian's first parameter (TeacherPPO checks the distribution)
            goal = batch.old_distribution_params[0].float() + row[:, SHIFT]
        w = row[:, FLAG] if self.weight == "flag" else row[:, GAIN] * row[:, FLAG]
        err = (actor.output_mean.float() - goal).square().mean(-1)
        return (err * w).sum() / w.sum().clamp(min=1e-12)


class TeacherPPO(PPO):
    """rsl-rl's PPO with the imitation term (``TeacherImitation``); its loss is logged as ``teacher``."""

    def __init__(self, *args, teacher_coef: float = 1.0, teacher_target: str = "label", teacher_weight: str = "flag",
                 **kwargs) -> None:
        if kwargs.get("symmetry_cfg"):
            raise ValueError("algorithm.teacher_coef and rsl-rl's symmetry extension cannot be combined")
        super().__init__(*args, **kwargs)
        self.symmetry = TeacherImitation(teacher_coef, teacher_target, teacher_weight)
        if teacher_target == "shift" and not isinstance(self.actor.distribution, GaussianDistribution):
            raise ValueError("algorithm.teacher_target='shift' needs policy.distribution='gaussian' (it moves the "
                             "Gaussian's mean)")

    def update(self) -> dict[str, float]:
        losses = super().update()
        losses["teacher"] = losses.pop("symmetry")
        return losses
