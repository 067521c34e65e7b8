"""The head's evolution strategies (``gennbv_warp.head_es``): the population's heads against the actor, its episode
scores against ``evaluate``, the antithetic estimate against a known gradient, and the command line's snapshots."""

import os

import pytest
import torch
from tensordict import TensorDict

from gennbv_warp import head_es
from gennbv_warp.policies.learned import LearnedPolicy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = os.path.join(ROOT, "checkpoints", "nbv_houses.pt")


pytestmark = pytest.mark.usefixtures("shared_scene_cache")


@pytest.fixture(scope="module")
def policy():
    return LearnedPolicy.from_checkpoint(SHIPPED)


def _obs(policy, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({k: torch.rand(n, *v, generator=g) for k, v in policy.obs_shapes.items()}, batch_size=[n])


def test_each_group_acts_with_its_own_head_and_the_start_is_the_actor(policy):
    population = head_es.HeadPopulation(policy.model, (2, 4))
    obs = _obs(policy, 6)  # 3 groups of 2 envs
    theta = population.theta0
    eps = torch.randn(theta.numel(), generator=torch.Generator().manual_seed(1))
    thetas = torch.stack([theta, theta + 0.01 * eps, theta])
    with torch.inference_mode():
        actions = population.actions(obs, thetas)
        reference = policy.model(obs)
    assert torch.allclose(actions[[0, 1, 4, 5]], reference[[0, 1, 4, 5]], atol=1e-5)
    assert not torch.allclose(actions[2:4], reference[2:4], atol=1e-3)
    state = population.state_dict_with(policy.model.state_dict(), thetas[1])
    changed = {k for k, v in state.items() if not torch.equal(v, policy.model.state_dict()[k])}
    assert changed == {"mlp.2.weight", "mlp.2.bias", "mlp.4.weight", "mlp.4.bias"}


def test_a_layer_that_is_not_a_linear_is_refused_in_one_line(policy):
    with pytest.raises(head_es.UsageError) as err:
        head_es.HeadPopulation(policy.model, (1,))
    assert "\n" not in str(err.value) and "choose from [0, 2, 4]" in str(err.value)


def test_the_start_row_scores_what_evaluate_scores_on_the_same_buildings(policy):
    from gennbv_warp.evaluate import build_eval_task, evaluate
    from gennbv_warp.scenes import load_scenes

    scenes = load_scenes("houses-train", count=2, progress=False)
    views = 4
    reference = evaluate(build_eval_task(scenes, views, task_cfg=policy.task_cfg), policy, views, progress=False)
    assert not reference.collisions.any()  # the mean action throughout, as the population flies
    cfg = head_es.HeadESCfg(pairs=1, slots=2, views=views)
    from gennbv_warp.tasks import make_task

    env = make_task(policy.task_name, num_envs=(2 * cfg.pairs + 2) * cfg.slots, scenes=scenes, eval_views=views,
                    cfg=policy.task_cfg)
    population = head_es.HeadPopulation(policy.model, cfg.layers)
    theta = population.theta0
    thetas = torch.stack([theta + 0.05, theta - 0.05, theta, theta])
    placement = (torch.arange(2).repeat(4), torch.zeros(8), torch.ones(8))
    scores = head_es.episode_scores(env, population, thetas, placement, views)
    expected = torch.as_tensor(reference.scan_curves.mean(axis=1), dtype=torch.float32)
    assert torch.allclose(scores[2], expected, atol=1e-5) and torch.allclose(scores[3], expected, atol=1e-5)
    assert not torch.allclose(scores[0], expected, atol=1e-4)  # a perturbed head flies elsewhere
    assert torch.equal(env.sim.scene_ids.cpu(), placement[0].to(env.sim.scene_ids.dtype))
    occupancy = head_es.episode_scores(env, population, thetas, placement, views, "occupancy")
    both = head_es.episode_scores(env, population, thetas, placement, views, "both")
    expected_occ = torch.as_tensor(reference.curves.mean(axis=1), dtype=torch.float32)
    assert torch.allclose(occupancy[2], expected_occ, atol=1e-5)
    assert torch.allclose(both[3], 0.5 * (expected + expected_occ), atol=1e-5)
    budgets = head_es.episode_scores(env, population, thetas, placement, views, score_views=(1, 3))
    curve = torch.as_tensor(reference.scan_curves, dtype=torch.float32)  # [slots, views]: first-V Mean AUCs
    assert torch.allclose(budgets[2], 0.5 * (curve[:, 0] + curve[:, :3].mean(dim=1)), atol=1e-5)
    for wrong in ((views + 1,), (0, views)):  # a budget past the episode would be counted without being scored
        with pytest.raises(ValueError, match="every budget must lie in 1..views"):
            head_es.episode_scores(env, population, thetas, placement, views, score_views=wrong)


def test_a_placement_of_the_wrong_length_is_refused(policy):
    from gennbv_warp.tasks import make_task

    env = make_task(policy.task_name, num_envs=2, scenes="houses-train", eval_views=2, cfg=policy.task_cfg)
    with pytest.raises(ValueError, match="2 envs but 1 scene ids"):
        env.reset_idx(torch.arange(2), log=False, placement=(torch.zeros(1), torch.zeros(2), torch.ones(2)))


def test_the_antithetic_estimate_points_up_a_known_gradient_whatever_the_score_scale():
    g = torch.Generator().manual_seed(0)
    target, theta = torch.randn(20, generator=g), torch.zeros(20)

    def score(t):  # a concave bowl with its top at target: gradient 2 (target - theta)
        return -((t - target) ** 2).sum(-1)

    eps = torch.randn(4000, 20, generator=g)
    sigma = 0.01
    est = head_es.ascent_direction(eps, score(theta + sigma * eps), score(theta - sigma * eps), sigma)
    true = 2 * (target - theta)
    assert torch.nn.functional.cosine_similarity(est, true, dim=0) > 0.95
    scaled = head_es.ascent_direction(eps, 10 * score(theta + sigma * eps), 10 * score(theta - sigma * eps), sigma)
    assert torch.allclose(scaled, est, rtol=1e-4)
    ties = head_es.ascent_direction(eps[:3], torch.ones(3), torch.ones(3), sigma)
    assert torch.equal(ties, torch.zeros(20))
    adam = head_es.Adam(theta, lr=0.05)
    for _ in range(300):  # Adam on fresh estimates climbs to the top
        eps = torch.randn(64, 20, generator=g)
        theta = adam.step(theta, head_es.ascent_direction(eps, score(theta + sigma * eps),
                                                          score(theta - sigma * eps), sigma))
    assert float((theta - target).norm()) < 0.1 * float(target.norm())


def test_the_command_line_writes_snapshots_that_play_loads(tmp_path, capsys):
    out = tmp_path / "es"
    code = head_es.main(["--checkpoint", SHIPPED, "--out", str(out), "--scenes", "houses-train", "--num_scenes", "2",
                         "--pairs", "1", "--slots", "2", "--views", "2", "--score_views", "1,2", "--generations", "2",
                         "--save_interval", "1", "--device", "cpu"])
    assert code == 0
    rows = (out / "head_es.csv").read_text().strip().splitlines()
    assert rows[0].startswith("generation,score,vs_start") and len(rows) == 3
    assert float(rows[1].split(",")[2]) == 0.0  # the first generation's theta is the start
    snap = LearnedPolicy.from_checkpoint(str(out / "model_2.pt"))
    assert snap.infos["head_es"]["generations"] == 2 and snap.infos["head_es"]["layers"] == [4]
    assert snap.infos["head_es"]["score_views"] == [1, 2]
    start = torch.load(SHIPPED, map_location="cpu", weights_only=True)["actor_state_dict"]
    changed = {k for k, v in snap.model.state_dict().items() if not torch.equal(v, start[k])}
    assert changed == {"mlp.4.weight", "mlp.4.bias"}
    assert all(torch.isfinite(v).all() for v in snap.model.state_dict().values())  # one pair: no std of one number
    assert head_es.main(["--checkpoint", SHIPPED, "--out", str(out), "--layers", "1", "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("python -m gennbv_warp.head_es: error: --layers 1")
    for flags in (["--sigma", "0"], ["--lr", "nan"], ["--score_views", "20,31"], ["--device", "foo"],
                  ["--out", str(out / "head_es.csv")]):
        assert head_es.main(["--checkpoint", "no_such.pt", "--out", str(out), *flags]) == 2  # before the checkpoint
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and flags[0] in err[0], err
