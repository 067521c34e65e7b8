"""The ground-truth teacher (tasks/teacher.py): its labels against a brute-force search over its candidates, one
simulator step each; the labels reaching rsl-rl's rollout storage beside their own states; the imitation loss against
a hand-computed masked mean; and the checks around it."""

import copy
import inspect

import pytest
import torch
import trimesh
from tensordict import TensorDict

from gennbv_warp.cli import UsageError, check_settings
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import Simulator
from gennbv_warp.tasks import RunnerCfg, get_task_cfg, make_task
from gennbv_warp.tasks.runner import NBVOnPolicyRunner
from gennbv_warp.tasks.teacher import TEACHER_COLUMNS, TEACHER_GROUP, TeacherImitation

SMALL = {"sim": {"res": 16, "obs_res": 16, "grid_res": 8}, "env": {"max_episode_length": 6}}


@pytest.fixture(scope="module")
def scenes():
    out = []
    for i, (sx, sy, sz) in enumerate([(6.0, 5.0, 4.0), (4.0, 7.0, 5.0)]):
        m = trimesh.creation.box(extents=(sx, sy, sz))
        m.apply_translation((0.0, 0.0, sz / 2))
        out.append(scene_from_trimesh(m, f"box{i}", num_samples=4000))
    return out


def teacher_task(scenes, envs=3, candidates=6, sigma=0.5):
    teacher = {"envs": envs, "candidates": candidates, "sigma": sigma, "res": 16}
    return make_task("nbv_houses", num_envs=4, scenes=scenes, **SMALL, teacher=teacher)


def brute_force_gains(env, candidates):
    """[m, k] coverage gain of each candidate action from each env's state: one 1-env simulator step each."""
    one = Simulator(env.sim.pool, 1, cfg=env.teacher.scorer.cfg, device="cpu")  # its image size
    m, k, _ = candidates.shape
    gains = torch.zeros(m, k)
    for i in range(m):
        for j in range(k):
            ids = torch.tensor([i])
            pose = env.actions_to_poses(candidates[i, j][None], env_ids=ids)
            one.load_state(env.sim, ids)
            one.step(pose, via=env.move_waypoints(env.sim.poses[ids], pose, ids))
            gains[i, j] = -1.0 if bool(one.collided[0]) else float(one.coverage[0] - env.sim.coverage[i])
    return gains


def test_labels_are_the_best_candidate_by_a_brute_force_search(scenes):
    env = teacher_task(scenes)
    obs = env.get_observations()
    torch.manual_seed(0)
    for _ in range(3):
        actions = torch.rand(env.num_envs, 5) * 2.4 - 1.2  # some out of range: the label starts from the sanitized
        state = obs.clone()  # the pre-step observation, to find the labels in
        before = (env.sim.poses.clone(), env.sim.coverage.clone())
        label = obs[TEACHER_GROUP]
        env.teacher.label(env.sanitize_actions(actions.clone()), label)
        cand = env.teacher.candidates.clone()
        torch.testing.assert_close(cand[:, 0], actions[:3].clamp(-1, 1))
        gains = brute_force_gains(env, cand)
        top, best = gains.max(1)
        torch.testing.assert_close(label[:3, :5], cand[torch.arange(3), best])
        torch.testing.assert_close(label[:3, 6], (top - gains[:, 0].clamp(min=0)).clamp(min=0), atol=1e-6, rtol=0)
        torch.testing.assert_close(label[:3, 7:], label[:3, :5] - cand[:, 0])
        assert label[:3, 5].tolist() == (top > -1).float().tolist() and label[3].tolist() == [0.0] * TEACHER_COLUMNS
        assert torch.equal(env.sim.poses, before[0]) and torch.equal(env.sim.coverage, before[1])  # state untouched
        assert torch.equal(state["grid"], obs["grid"])
        obs, *_ = env.step(actions)


def test_no_label_where_every_candidate_collides_and_no_negative_gain(scenes, monkeypatch):
    """A state whose candidates all collide (gain -1 each) gets no label, and a label whose gain over the executed
    action is below 0 (every candidate loses coverage) weighs 0, so the "gain" weight never pushes the mean away."""
    import sys

    env = teacher_task(scenes, candidates=4)
    gains = torch.tensor([[-1.0, -1.0, -1.0, -1.0], [-0.02, -0.01, -0.03, -0.05], [0.01, 0.04, -1.0, 0.02]])
    monkeypatch.setattr(sys.modules[type(env.teacher).__module__], "one_step_gain", lambda *args: gains.flatten())
    label = torch.zeros(env.num_envs, TEACHER_COLUMNS)
    env.teacher.label(torch.zeros(env.num_envs, 5), label)
    assert label[:3, 5].tolist() == [0.0, 1.0, 1.0]
    torch.testing.assert_close(label[:3, 6], torch.tensor([0.0, 0.0, 0.03]))


def teacher_runner(env, tmp_path, **algorithm):
    """A small TeacherPPO runner whose update all but fits the teacher's goals (coefficient 1000, lr 1e-2)."""
    runner_cfg = RunnerCfg()
    for key, value in {"num_steps_per_env": 5, "save_interval": 100}.items():
        setattr(runner_cfg, key, value)
    runner_cfg.algorithm.teacher_coef, runner_cfg.algorithm.learning_rate = 1000.0, 1e-2  # 20 steps: fit 10 labels
    runner_cfg.algorithm.use_mixed_precision = False
    for key, value in algorithm.items():
        setattr(runner_cfg.algorithm, key, value)
    runner_cfg.policy.hidden_dims, runner_cfg.policy.embed_dim = (32, 32), 32
    runner = NBVOnPolicyRunner(env, runner_cfg.to_rsl(env.obs_groups), str(tmp_path), device="cpu")
    assert type(runner.alg).__name__ == "TeacherPPO"
    return runner


def fit_errors(runner, goals):
    """The actor's mean squared error to ``goals`` [steps, 2, 5] on the first 2 envs' stored states, before and after
    one learning iteration (which collects the states)."""
    before = copy.deepcopy(runner.alg.get_policy())
    runner.learn(1)
    obs = runner.alg.storage.observations[:, :2].flatten(0, 1)
    with torch.no_grad():
        return [(policy(obs) - goals(runner.alg.storage).flatten(0, 1)).square().mean().item()
                for policy in (before, runner.alg.get_policy())]


def test_labels_reach_the_rollout_storage_beside_their_states_and_the_update_imitates_them(scenes, tmp_path):
    """A teacher with a tiny sigma labels (almost) the action taken: the stored label must match the stored action of
    the same transition (a label one step off would differ by a whole policy sample). With a large coefficient the
    update then moves the actor's mean towards the stored labels."""
    torch.manual_seed(0)
    env = teacher_task(scenes, envs=2, candidates=3, sigma=1e-4)
    runner = teacher_runner(env, tmp_path)
    errors = fit_errors(runner, lambda storage: storage.observations[TEACHER_GROUP][:, :2, :5])
    assert errors[1] < 0.6 * errors[0], errors  # the term detached: 0.25 -> 0.30
    storage = runner.alg.storage
    label = storage.observations[TEACHER_GROUP]  # [steps, envs, TEACHER_COLUMNS]
    assert torch.all(label[:, :2, 5] == 1.0) and torch.all(label[:, 2:] == 0.0)
    torch.testing.assert_close(label[:, :2, :5], storage.actions[:, :2].clamp(-1, 1), atol=1e-3, rtol=0)
    infos = runner.checkpoint_infos()
    assert TEACHER_GROUP not in infos["obs_shapes"] and TEACHER_GROUP not in runner.cfg["obs_groups"]["actor"]


def test_the_shift_target_moves_the_sampling_mean_by_the_teachers_correction(scenes, tmp_path):
    """``teacher_target = "shift"``: the goal is the stored mean of each transition plus its label minus its executed
    action, which the update fits, and which differs from the label itself by the policy's sampling noise."""
    torch.manual_seed(0)
    env = teacher_task(scenes, envs=2, candidates=4, sigma=0.5)
    runner = teacher_runner(env, tmp_path, teacher_target="shift")

    def goals(storage):
        return storage.distribution_params[0][:, :2] + storage.observations[TEACHER_GROUP][:, :2, 7:]

    errors = fit_errors(runner, goals)
    assert errors[1] < 0.6 * errors[0], errors
    storage = runner.alg.storage
    label = storage.observations[TEACHER_GROUP][:, :2]
    assert (label[..., 7:].abs().sum(-1) > 0).any()  # some perturbation won
    off = (goals(storage) - label[..., :5]).square().mean().item()
    assert off > 4 * errors[1], (off, errors)  # the fitted goal is not the label


def test_the_imitation_loss_is_the_weighted_mean_squared_error_to_its_goal():
    class Actor:
        output_mean = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0], [0.5, 0, 0, 0, 0]])

    # rows: label (5), flag, gain over the executed action, label - executed (5)
    rows = torch.tensor([[1.0, 0, 0, 0, 0, 1, 0.03, 0.5, 0, 0, 0, 0],
                         [9.0, 9, 9, 9, 9, 0, 0.00, 9.0, 9, 9, 9, 9],
                         [0.0, 0, 0, 0, 1, 1, 0.01, 0.0, 0, 0, 0, -0.5]])
    old_mean = torch.tensor([[0.2, 0, 0, 0, 0], [0.0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0.5]])
    batch = type("Batch", (), {"observations": TensorDict({TEACHER_GROUP: rows}, batch_size=[3]),
                               "old_distribution_params": (old_mean, torch.ones(3, 5))})()

    def loss(target="label", weight="flag"):
        return TeacherImitation(2.0, target, weight).compute_loss(Actor(), batch, 3).item()

    label_err, shift_err = [1.0 / 5, (0.25 + 1.0) / 5], [0.7**2 / 5, 0.0]  # rows 0 and 2; row 1 is unlabelled
    assert loss() == pytest.approx(sum(label_err) / 2)
    assert loss(weight="gain") == pytest.approx((0.03 * label_err[0] + 0.01 * label_err[1]) / 0.04)
    assert loss("shift") == pytest.approx(sum(shift_err) / 2)
    assert loss("shift", "gain") == pytest.approx(0.03 * shift_err[0] / 0.04)
    batch.observations[TEACHER_GROUP][:, 6] = 0.0
    assert loss(weight="gain") == 0.0  # no gain anywhere: no pull
    with pytest.raises(ValueError, match="teacher_target='mean'"):
        TeacherImitation(1.0, "mean")


def test_the_teacher_and_its_loss_go_together_and_not_into_evaluation(scenes):
    task_cfg, runner_cfg = get_task_cfg("nbv_houses"), RunnerCfg()
    task_cfg.teacher.envs = 4
    with pytest.raises(UsageError, match="teacher.envs=4"):
        check_settings(task_cfg, runner_cfg)
    runner_cfg.algorithm.teacher_coef = -0.5
    with pytest.raises(UsageError, match="teacher_coef=-0.5: must be >= 0"):
        check_settings(task_cfg, runner_cfg)
    runner_cfg.algorithm.teacher_coef = 0.5
    check_settings(task_cfg, runner_cfg)
    runner_cfg.algorithm.teacher_weight = "gains"
    with pytest.raises(UsageError, match="algorithm.teacher_weight='gains': must be one of flag, gain"):
        check_settings(task_cfg, runner_cfg)
    runner_cfg.algorithm.teacher_weight = "gain"
    assert runner_cfg.to_rsl(["grid"])["algorithm"]["class_name"].endswith("TeacherPPO")
    assert RunnerCfg().to_rsl(["grid"])["algorithm"]["class_name"] == "PPO"
    env = make_task("nbv_houses", num_envs=2, scenes=scenes, eval_views=3, **SMALL, teacher={"envs": 2})
    assert env.teacher is None and TEACHER_GROUP not in env.get_observations().keys()


def test_the_rsl_rl_hooks_the_teacher_relies_on_exist():
    """PPO.update adds the symmetry slot's loss, and the storage copies whole observation TensorDicts."""
    from rsl_rl.algorithms import PPO
    from rsl_rl.storage import RolloutStorage

    update = inspect.getsource(PPO.update)
    assert "self.symmetry.augment_batch(batch, original_batch_size)" in update
    assert "loss = loss + self.symmetry.mirror_loss_coeff * symmetry_loss" in update
    assert "self.observations[self.step].copy_(transition.observations)" in inspect.getsource(
        RolloutStorage.add_transition)
