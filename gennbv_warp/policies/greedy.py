"""``greedy`` (beyond the paper): one-step lookahead with the batched simulator, an upper reference for learned
policies.

At every step each env samples K candidate poses in the action box (collision-free, as ``random``), a second
:class:`~gennbv_warp.simulator.Simulator` with N x K envs over the same ``ScenePool`` copies the state of each env into
its K candidate envs (``load_state``), takes one step to all candidates at once, and the env moves to the candidate
with the largest coverage (CR) gain (ties: the first). The scorer renders coarser images (``res``, 32 px by default)
with the main grid, frame and collision settings, so a gain is a slightly lower estimate of the main simulator's.

``greedy_orbit`` does the same over the moves of the orbit action frame (``tasks/orbit_actions.py``): its candidates
are uniform actions of that frame from each env's current pose, so it is the one-step ceiling of a policy acting in
that frame, on a task with ``actions.mode = "orbit"`` (its azimuth step, distance and height ranges).
"""

from __future__ import annotations

import dataclasses

import torch

from .baselines import CollisionQuery, _Seeded, check_option, pose_box, resample_colliding, sample_free_poses


class GreedyPolicy(_Seeded):
    """Picks, per env, the best of ``candidates`` sampled views by one-step coverage (CR) gain.

    Args:
        candidates: K, candidates per env and step (default 64).
        res: image resolution of the scoring simulator, pixels (None: the main one's).
        seed: seeds the candidate sampler.
    """

    name = "greedy"

    def __init__(self, candidates: int = 64, res: int | None = 32, seed: int = 0, retries: int = 32):
        super().__init__(seed)
        self.candidates = check_option(self.name, "candidates", candidates, low=1, strict=False, integer=True)
        self.res = check_option(self.name, "res", res, low=1, strict=False, integer=True, allow_none=True)
        self.retries = check_option(self.name, "retries", retries, low=1, strict=False, integer=True)
        self.scorer = None
        self._scorer_for = None  # (main simulator, K) the scorer was built for

    def reset(self, env) -> None:
        sim = env.sim
        n, k = sim.num_envs, self.candidates
        dev = sim.poses.device
        if self._scorer_for is None or self._scorer_for[0] is not sim or self._scorer_for[1] != k:  # once per sim
            self.scorer = scorer_simulator(sim, n * k, self.res)
            self._scorer_for = (sim, k)
        self.query = CollisionQuery.from_sim(sim)
        self.lo, self.hi = pose_box(env)
        self._src = torch.arange(n, device=dev).repeat_interleave(k)
        self._rows = torch.arange(n, device=dev)
        self._gen(dev)

    @torch.no_grad()
    def act(self, env, obs) -> torch.Tensor:
        sim, n, k = env.sim, env.sim.num_envs, self.candidates
        current = sim.poses[self._src]
        cand = self.sample_candidates(env, current)
        gain = one_step_gain(self.scorer, env, self._src, current, cand).view(n, k)
        best = gain.argmax(1)
        return cand.view(n, k, 5)[self._rows, best]

    def sample_candidates(self, env, current: torch.Tensor) -> torch.Tensor:
        """[N K, 5] collision-free candidate poses, K per env, from ``current`` [N K, 5]: uniform in the pose box."""
        return sample_free_poses(self.query, self.lo, self.hi, current, self._src, self.generator, self.retries)


class OrbitGreedyPolicy(GreedyPolicy):
    """``greedy_orbit``: :class:`GreedyPolicy` over the orbit frame's moves (uniform actions of that frame)."""

    name = "greedy_orbit"  # in ORBIT_FRAME_BASELINES: evaluated on a task in the orbit frame

    def sample_candidates(self, env, current: torch.Tensor) -> torch.Tensor:
        from gennbv_warp.tasks.orbit_actions import orbit_poses

        src, gen = self._src, self.generator
        aim, size, cfg = env.aim_points[src], env.scene_sizes[src], env.cfg.actions

        def draw() -> torch.Tensor:
            actions = torch.rand(len(src), 5, generator=gen, device=current.device) * 2.0 - 1.0
            return orbit_poses(actions, current, aim, size, env.action_lo, env.action_hi, cfg)

        return resample_colliding(self.query, current, src, draw, self.retries)


def scorer_simulator(sim, num_envs: int, res: int | None):
    """A second simulator of ``num_envs`` envs over ``sim``'s scenes, for one-step lookahead: ``sim``'s config with
    images of ``res`` pixels (None: ``sim``'s; never more) and no stored hits or occupancy probability (it reads
    coverage only)."""
    from gennbv_warp.simulator import Simulator

    res = sim.cfg.res if res is None else min(int(res), sim.cfg.res)
    ir = sim.cfg.integrate_res if sim.cfg.integrate_res is None else min(sim.cfg.integrate_res, res)
    cfg = dataclasses.replace(sim.cfg, res=res, integrate_res=ir, store_hits=False, store_occupancy_prob=False)
    return Simulator(sim.pool, num_envs, cfg=cfg, device=sim.device)


def one_step_gain(scorer, env, src: torch.Tensor, current: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
    """[M] the coverage (CR) gain of moving env ``src[i]`` of ``env`` from ``current[i]`` to ``cand[i]`` (poses [M, 5]),
    flown as the task flies its moves, -1 where the move collides. ``scorer`` has M envs (``scorer_simulator``); its
    state is overwritten."""
    scorer.load_state(env.sim, src)
    scorer.step(cand, via=env.move_waypoints(current, cand, src))
    gain = scorer.coverage - env.sim.coverage[src]
    return torch.where(scorer.collided.bool(), torch.full_like(gain, -1.0), gain)
