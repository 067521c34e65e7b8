"""Evolution strategies on the actor's head: fine-tune a trained policy on the scanned Mean AUC that evaluation scores.

PPO optimizes the return of the policy's samples; evaluation flies its mean action. Every PPO fine-tune of a policy
at its plateau stays level for about a hundred iterations and then drifts down in the mean action's Mean AUC while the
sampled return stays flat (docs/training.md). This fine-tune optimizes the mean action's own score instead, with
antithetic evolution strategies (Salimans et al. 2017) on a few layers of the head (by default its output layer:
5 x 256 + 5 numbers):
- each generation draws ``slots`` training buildings (with their yaws and scales) and ``pairs`` directions eps;
- the policy with its layers at theta + sigma eps and theta - sigma eps, the current theta and the start each fly a
  30-view evaluation episode on every one of those buildings, all in one batched task of (2 pairs + 2) x slots envs;
- the step follows the pairs' differences of scanned Mean AUC (``--score``: the occupancy CR's, or the mean of both;
  normalised, so sigma and the scale of the score drop out) through Adam; ``--score_views 20,30`` scores the mean of
  the Mean AUCs over the first 20 and the first 30 views, so that shorter budgets (the objects' 20 views) count too.
Each pair sees the same buildings, so building-to-building spread cancels, and "vs start" is the paired gain of the
current theta over the start on that generation's buildings (a running check, not a validation score: pick the
snapshot with ``python -m gennbv_warp.quality_curve OUT --scenes houses-val,structures-val,zeroad-val``).

    python -m gennbv_warp.head_es --checkpoint checkpoints/nbv_houses.pt --out runs/head_es --max_minutes 5
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import asdict, dataclass
from typing import Sequence

import torch

from gennbv_warp.cli import UsageError

DEFAULT_SCENES = "houses-train:0.4,structures-train:0.3,zeroad-train:0.3"


@dataclass
class HeadESCfg:
    pairs: int = 64  # antithetic directions a generation
    slots: int = 32  # buildings a generation, each flown by every perturbation
    sigma: float = 0.01  # the perturbations' std, in weight units
    lr: float = 1e-3  # Adam's step
    layers: tuple[int, ...] = (4,)  # indices of the head MLP's Linear layers perturbed (4: the output layer)
    views: int = 30
    score: str = "scanned"  # the CR whose Mean AUC is scored: "scanned", "occupancy" or "both" (their mean)
    seed: int = 0
    score_views: tuple[int, ...] = ()  # view budgets V <= views scored, the mean of each first-V Mean AUC (): views


SCORES = ("scanned", "occupancy", "both")


def coverage_of(sim, score: str) -> torch.Tensor:
    """[N] the coverage that ``score`` names (``HeadESCfg.score``) after the current view."""
    if score == "scanned":
        return sim.scanned_coverage.float()
    if score == "occupancy":
        return sim.occupancy_coverage.float()
    return 0.5 * (sim.scanned_coverage.float() + sim.occupancy_coverage.float())


class HeadPopulation:
    """The head's ``layers`` of ``model`` (a ``MultiSourceModel`` actor) as one flat vector theta, and the head run with
    a different theta for each group of envs: env e belongs to group e // slots."""

    def __init__(self, model: torch.nn.Module, layers: Sequence[int]) -> None:
        self.model, self.layers = model, tuple(int(i) for i in layers)
        bad = [i for i in self.layers if not 0 <= i < len(model.mlp) or not isinstance(model.mlp[i], torch.nn.Linear)]
        if bad or not self.layers:
            linear = [i for i, m in enumerate(model.mlp) if isinstance(m, torch.nn.Linear)]
            raise UsageError(f"--layers {','.join(map(str, bad)) or '(none)'}: not a Linear of the actor's head; "
                             f"choose from {linear}")
        self.shapes = [(model.mlp[i].weight.shape, model.mlp[i].bias.shape) for i in self.layers]
        self.theta0 = torch.cat([t.detach().flatten() for i in self.layers
                                 for t in (model.mlp[i].weight, model.mlp[i].bias)]).float()

    def unpack(self, thetas: torch.Tensor) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        """thetas [P, D] -> {layer: (weights [P, out, in], biases [P, out])}."""
        out, k = {}, 0
        for i, (ws, bs) in zip(self.layers, self.shapes):
            nw, nb = ws.numel(), bs.numel()
            out[i] = (thetas[:, k:k + nw].reshape(-1, *ws), thetas[:, k + nw:k + nw + nb])
            k += nw + nb
        return out

    def actions(self, obs, thetas: torch.Tensor) -> torch.Tensor:
        """The mean actions [P * slots, 5] of group p's head (layers from ``thetas[p]``) for its envs' ``obs``."""
        groups = self.unpack(thetas)
        x = self.model.get_latent(obs)
        for i, layer in enumerate(self.model.mlp):
            if i in groups:
                w, b = groups[i]
                x = torch.baddbmm(b[:, None, :], x.reshape(len(w), -1, x.shape[-1]), w.transpose(1, 2))
                x = x.reshape(-1, x.shape[-1])
            else:
                x = layer(x)
        return x

    def state_dict_with(self, state_dict: dict, theta: torch.Tensor) -> dict:
        """A copy of the actor ``state_dict`` with its perturbed layers set from ``theta`` [D]."""
        out = dict(state_dict)
        for i, (w, b) in self.unpack(theta[None].cpu()).items():
            out[f"mlp.{i}.weight"] = w[0].to(state_dict[f"mlp.{i}.weight"].dtype).clone()
            out[f"mlp.{i}.bias"] = b[0].to(state_dict[f"mlp.{i}.bias"].dtype).clone()
        return out


@torch.inference_mode()
def budgets_outside(score_views: Sequence[int], views: int) -> list[int]:
    """The view budgets of ``score_views`` that a ``views``-view episode cannot score (outside 1..views)."""
    return [v for v in score_views if not 1 <= int(v) <= views]


def episode_scores(env, population: HeadPopulation, thetas: torch.Tensor, placement, views: int,
                   score: str = "scanned", score_views: Sequence[int] = ()) -> torch.Tensor:
    """Mean AUC [P, slots] (of the CR ``score`` names, ``coverage_of``) of each theta's mean-action policy over
    ``views`` views, env e placed at ``placement``'s (scene id, yaw, scale) of its slot e % slots. With
    ``score_views`` (budgets V <= views), the mean over V of the Mean AUC over the first V views: the policy does not
    observe the budget, so that is the Mean AUC of a V-view episode."""
    budgets = set(score_views or (views,))
    if budgets_outside(budgets, views):
        raise ValueError(f"score_views {sorted(budgets)}: every budget must lie in 1..views ({views})")
    env.reset_idx(torch.arange(env.num_envs, device=env.device), log=False, placement=placement)
    env.compute_observations()
    obs = env.get_observations()
    total = torch.zeros(env.num_envs, device=env.device)
    scores = torch.zeros(env.num_envs, device=env.device)
    for view in range(1, views + 1):
        poses = env.actions_to_poses(population.actions(obs, thetas))
        obs, _, _, _ = env.step(env.poses_to_actions(poses))
        total += coverage_of(env.sim, score)
        if view in budgets:
            scores += total / view
    return (scores / len(budgets)).reshape(len(thetas), -1)


def ascent_direction(eps: torch.Tensor, plus: torch.Tensor, minus: torch.Tensor, sigma: float) -> torch.Tensor:
    """The antithetic estimate of the score's gradient direction [D] from directions ``eps`` [K, D] and the scores of
    theta +- sigma eps [K]; the differences are divided by their root mean square (a step size free of the score's
    scale; all ties: no step)."""
    diff = plus - minus
    return (diff / diff.pow(2).mean().sqrt().clamp_min(1e-12)) @ eps / (len(eps) * sigma)


class Adam:
    """Adam (Kingma and Ba 2015) ascending a flat parameter vector."""

    def __init__(self, theta: torch.Tensor, lr: float, betas=(0.9, 0.999), eps: float = 1e-8) -> None:
        self.lr, self.betas, self.eps, self.t = float(lr), betas, eps, 0
        self.m, self.v = torch.zeros_like(theta), torch.zeros_like(theta)

    def step(self, theta: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
        self.t += 1
        b1, b2 = self.betas
        self.m.mul_(b1).add_(grad, alpha=1 - b1)
        self.v.mul_(b2).addcmul_(grad, grad, value=1 - b2)
        m_hat, v_hat = self.m / (1 - b1 ** self.t), self.v / (1 - b2 ** self.t)
        return theta + self.lr * m_hat / (v_hat.sqrt() + self.eps)


def draw_placement(env, slots: int, domain_rand, generator: torch.Generator, n_groups: int):
    """(scene ids, yaws, scales) [n_groups * slots]: ``slots`` draws of the task's mixture and of the training
    task's yaw and scale randomization (``domain_rand``, its ``DomainRandCfg``), repeated for every group."""
    scenes = env.scene_sampler(slots, generator)
    yaw, scale = env.draw_yaw_scale(slots, domain_rand, generator)
    return tuple(t.repeat(n_groups) for t in (scenes, yaw, scale))


def build(checkpoint: str, scenes: str | None, num_scenes: int | None, cfg: HeadESCfg, device: str):
    """(policy, env, population): the checkpoint's actor, the evaluation task of (2 pairs + 2) x slots envs over the
    scene mixture (default: the one the checkpoint was trained on) and the actor's head as a ``HeadPopulation``."""
    from gennbv_warp.policies.learned import LearnedPolicy
    from gennbv_warp.tasks import make_task
    from gennbv_warp.tasks.mixture import load_mixture

    policy = LearnedPolicy.from_checkpoint(checkpoint, device)
    population = HeadPopulation(policy.model, cfg.layers)
    spec = scenes or (policy.task_cfg.get("scenes") or {}).get("spec") or DEFAULT_SCENES
    mixture = load_mixture(spec, count=num_scenes)
    env = make_task(policy.task_name, num_envs=(2 * cfg.pairs + 2) * cfg.slots, device=device, scenes=mixture,
                    eval_views=cfg.views, cfg=policy.task_cfg)
    policy.reset(env)  # the task acts and observes as the actor's training task did
    return policy, env, population


def save_snapshot(path: str, checkpoint: str, population: HeadPopulation, theta: torch.Tensor, infos: dict) -> None:
    """A policy checkpoint (``play.py --checkpoint``, ``quality_curve``) of ``checkpoint`` with the head's layers
    set from ``theta``; its infos say how it was tuned (``head_es``)."""
    from gennbv_warp.checkpoint import derived_infos, load_checkpoint, save_checkpoint

    data = load_checkpoint(checkpoint)
    out_infos = derived_infos(data["infos"])
    out_infos["head_es"] = infos
    save_checkpoint(path, {"actor_state_dict": population.state_dict_with(data["actor_state_dict"], theta),
                           "iter": int(data.get("iter", 0)), "infos": out_infos})


def generation(env, population: HeadPopulation, theta: torch.Tensor, adam: Adam, cfg: HeadESCfg, domain_rand,
               rng: torch.Generator) -> tuple[torch.Tensor, float, float]:
    """One generation from ``theta``: (the next theta, theta's score, theta's paired gain over the start) on a new
    draw of ``cfg.slots`` buildings."""
    placement = draw_placement(env, cfg.slots, domain_rand, rng, 2 * cfg.pairs + 2)
    eps = torch.randn(cfg.pairs, theta.numel(), generator=rng, device=env.device)
    start = population.theta0.to(env.device)
    thetas = torch.cat([theta + cfg.sigma * eps, theta - cfg.sigma * eps, theta[None], start[None]])
    scores = episode_scores(env, population, thetas, placement, cfg.views, cfg.score, cfg.score_views).mean(dim=1)
    step = adam.step(theta, ascent_direction(eps, scores[:cfg.pairs], scores[cfg.pairs:-2], cfg.sigma))
    return step, float(scores[-2]), float(scores[-2] - scores[-1])


def run(args: argparse.Namespace) -> torch.Tensor:
    """The fine-tune of ``main``: snapshots ``OUT/model_<generation>.pt`` every ``--save_interval`` generations and
    at the end, one line a generation in ``OUT/head_es.csv``. Returns the last theta."""
    from tqdm import tqdm

    from gennbv_warp.tasks import get_task_cfg

    cfg = HeadESCfg(args.pairs, args.slots, args.sigma, args.lr, tuple(args.layers), args.views, args.score, args.seed,
                    tuple(args.score_views))
    policy, env, population = build(args.checkpoint, args.scenes, args.num_scenes, cfg, args.device)
    rng = torch.Generator(device=env.device).manual_seed(cfg.seed)
    theta0 = population.theta0.to(env.device)
    theta, adam, gains = theta0.clone(), Adam(theta0, cfg.lr), []
    domain_rand = get_task_cfg(policy.task_name, policy.task_cfg).domain_rand  # the training task's, not eval's
    mixture = ",".join(f"{n}:{w:g}" for n, w in zip(env.mixture.names, env.mixture.weights))
    infos = {"from": os.path.basename(args.checkpoint), **asdict(cfg), "layers": list(cfg.layers),
             "score_views": list(cfg.score_views), "scenes": mixture}
    os.makedirs(args.out, exist_ok=True)
    start = time.perf_counter()
    with open(os.path.join(args.out, "head_es.csv"), "w") as log, \
            tqdm(total=args.generations, desc="head ES", unit="gen") as bar:
        log.write("generation,score,vs_start,step_norm,seconds\n")
        for gen in range(1, args.generations + 1):
            t0 = time.perf_counter()
            theta, score, gain = generation(env, population, theta, adam, cfg, domain_rand, rng)
            gains.append(gain)
            log.write(f"{gen},{score:.5f},{gain:.5f},{float((theta - theta0).norm()):.5f},"
                      f"{time.perf_counter() - t0:.2f}\n")
            log.flush()
            bar.update(1)
            bar.set_postfix(score=f"{100 * score:.2f}", vs_start=f"{100 * sum(gains[-20:]) / len(gains[-20:]):+.2f}",
                            refresh=False)
            done = gen == args.generations or bool(args.max_minutes
                                                   and time.perf_counter() - start > 60 * args.max_minutes)
            if gen % args.save_interval == 0 or done:
                save_snapshot(os.path.join(args.out, f"model_{gen}.pt"), args.checkpoint, population, theta,
                              {**infos, "generations": gen})
            if done:
                break
    print(f"wrote {args.out}/model_<generation>.pt and head_es.csv; vs start over the last 20 generations: "
          f"{100 * sum(gains[-20:]) / len(gains[-20:]):+.2f} points of {cfg.score} Mean AUC (training buildings)")
    return theta


def _int_list(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None


def _parser() -> argparse.ArgumentParser:
    from gennbv_warp.cli import HelpFormatter

    d = HeadESCfg()
    p = argparse.ArgumentParser(prog="python -m gennbv_warp.head_es", description=__doc__.split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--checkpoint", required=True, help="the policy to fine-tune (a train.py checkpoint)")
    p.add_argument("--out", required=True, help="folder for the snapshots model_<generation>.pt and head_es.csv")
    p.add_argument("--scenes", default=None, help="training scene mixture (default: the checkpoint's own)")
    p.add_argument("--num_scenes", type=int, default=128, help="scenes loaded per mixture entry")
    p.add_argument("--pairs", type=int, default=d.pairs, help="antithetic directions a generation")
    p.add_argument("--slots", type=int, default=d.slots, help="buildings a generation")
    p.add_argument("--sigma", type=float, default=d.sigma, help="perturbation std (weight units)")
    p.add_argument("--lr", type=float, default=d.lr, help="Adam step size")
    p.add_argument("--layers", type=_int_list, default=list(d.layers), help="head Linear layers tuned (4: the output)")
    p.add_argument("--views", type=int, default=d.views, help="views an episode")
    p.add_argument("--score_views", type=_int_list, default=[],
                   help="view budgets scored, e.g. 20,30: the mean of their Mean AUCs (default: --views alone)")
    p.add_argument("--score", choices=SCORES, default=d.score, help="the CR whose Mean AUC is raised (both: the mean)")
    p.add_argument("--generations", type=int, default=300)
    p.add_argument("--max_minutes", type=float, default=None, help="stop after this wall time (a snapshot first)")
    p.add_argument("--save_interval", type=int, default=50, help="generations between snapshots")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--seed", type=int, default=d.seed)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gennbv_warp.head_es``; the project's errors as one line, exit code 2."""
    from gennbv_warp.cli import check_device, check_output_folder, require_at_least, run_cli

    def _main(argv):
        args = _parser().parse_args(argv)
        require_at_least(args, 1, "pairs", "slots", "views", "generations", "save_interval", "num_scenes")
        for name in ("sigma", "lr"):
            value = getattr(args, name)
            if not (math.isfinite(value) and value > 0):
                raise UsageError(f"--{name} {value}: must be a finite number > 0")
        bad = budgets_outside(args.score_views, args.views)
        if bad:
            raise UsageError(f"--score_views {','.join(map(str, bad))}: each must be in [1, --views {args.views}]")
        check_device(args.device)
        check_output_folder("--out", args.out)
        run(args)

    return run_cli(_main, "python -m gennbv_warp.head_es", argv)


if __name__ == "__main__":  # the package's main: its errors are the classes run_cli catches, not __main__'s
    from gennbv_warp.head_es import main as package_main

    raise SystemExit(package_main())
