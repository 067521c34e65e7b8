"""The scene curriculum: levels from the complexity ranking, promotion / demotion, sampling, and its use in the task.

References: hand-ranked complexity lists and level slices written out by hand, the documented move rule applied in
plain Python per env, scene areas from trimesh's own surface area, and chi-square tests of a mixture's weights.
"""

import numpy as np
import pytest
import torch
import trimesh
from scipy.stats import chisquare

from gennbv_warp.checkpoint import save_checkpoint
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.tasks import CurriculumCfg, RunnerCfg, SceneCurriculum, make_task, scene_complexity
from gennbv_warp.tasks.runner import NBVOnPolicyRunner

#            scene:   0    1    2    3    4    5    6
COMPLEXITY = [50.0, 10.0, 70.0, 20.0, 40.0, 60.0, 30.0]
# ranked: 1 (10), 3 (20), 6 (30), 4 (40), 0 (50), 5 (60), 2 (70); 3 levels of 7 -> sizes 2, 2, 3
LEVEL_SCENES = [{1, 3}, {6, 4}, {0, 5, 2}]


def make(num_envs=6, seed=0, **cfg):
    g = torch.Generator().manual_seed(seed)
    return SceneCurriculum(COMPLEXITY, CurriculumCfg(**{"enabled": True, "num_levels": 3, **cfg}), num_envs, "cpu", g)


def test_levels_slice_the_complexity_ranking():
    cur = make(max_init_level=0)
    assert cur.order.tolist() == [1, 3, 6, 4, 0, 5, 2]
    assert cur.starts.tolist() == [[0], [2], [4]] and cur.sizes.tolist() == [[2], [2], [3]]
    assert cur.levels.tolist() == [0] * 6  # max_init_level 0: everyone starts on the simplest level
    assert make(max_init_level=1, num_envs=200).levels.unique().tolist() == [0, 1]
    assert make(num_levels=1, max_init_level=0).sizes.tolist() == [[7]]
    with pytest.raises(ValueError, match="promote_coverage"):
        make(promote_coverage=0.5, demote_coverage=0.7)


# a mixture of the same scenes: source 0 = scenes 1, 3, 6 (10, 20, 30), source 1 = 0, 2, 4, 5 (50, 70, 40, 60)
SOURCE = [1, 0, 1, 0, 1, 1, 0]
# 3 levels: source 0 one scene each; source 1 slices 1, 1, 2 of its ranking 4 (40), 0 (50), 5 (60), 2 (70)
MIX_LEVEL_SCENES = [[{1}, {4}], [{3}, {0}], [{6}, {5, 2}]]


def test_mixture_levels_rank_each_source_and_keep_the_weights():
    g = torch.Generator().manual_seed(1)
    cur = SceneCurriculum(COMPLEXITY, CurriculumCfg(enabled=True, num_levels=3, max_init_level=2), 3000, "cpu", g,
                          source=SOURCE, weights=[1.0, 3.0])
    assert cur.order.tolist() == [1, 3, 6, 4, 0, 5, 2]
    assert cur.sizes.tolist() == [[1, 1], [1, 1], [1, 2]]
    envs = torch.arange(3000)
    counts = np.zeros((3, 2))
    for _ in range(4):
        for lvl, scene in zip(cur.levels.tolist(), cur.sample(envs).tolist()):
            k = SOURCE[scene]
            assert scene in MIX_LEVEL_SCENES[lvl][k]  # the env's level, within the drawn source
            counts[lvl, k] += 1
    for lvl in range(3):  # the weights hold on every level
        assert chisquare(counts[lvl], counts[lvl].sum() * np.array([0.25, 0.75])).pvalue > 1e-3
        assert chisquare(counts[lvl], counts[lvl].sum() * np.array([0.5, 0.5])).pvalue < 1e-6
    # a source with fewer scenes than levels repeats its scenes over neighbouring levels
    few = SceneCurriculum([1.0, 2.0, 5.0, 3.0, 4.0, 6.0], CurriculumCfg(enabled=True, num_levels=4), 4, "cpu", g,
                          source=[0, 0, 1, 1, 1, 1], weights=[0.5, 0.5])
    bands = [[few.order[few.starts[lv, k] + i].item() for i in range(few.sizes[lv, k])] for lv in range(4)
             for k in range(2)]
    assert bands == [[0], [3], [0], [4], [1], [2], [1], [5]]
    with pytest.raises(ValueError, match="at least one"):
        SceneCurriculum(COMPLEXITY, CurriculumCfg(enabled=True), 2, "cpu", g, source=[0] * 7, weights=[0.5, 0.5])


def test_each_env_draws_its_scenes_from_its_level():
    cur = make(num_envs=300, max_init_level=2)
    envs = torch.arange(300)
    seen = [set() for _ in range(3)]
    for _ in range(20):
        for lvl, scene in zip(cur.levels.tolist(), cur.sample(envs).tolist()):
            assert scene in LEVEL_SCENES[lvl]
            seen[lvl].add(scene)
    assert seen == LEVEL_SCENES  # uniform within a level: every scene of every level turns up


def test_promotion_demotion_and_passing_the_top():
    cur = make(num_envs=6, max_init_level=0, promote_coverage=0.9, demote_coverage=0.6)
    cur.levels[:] = torch.tensor([0, 1, 2, 2, 1, 0])
    coverage = torch.tensor([0.95, 0.95, 0.7, 0.95, 0.3, 0.3])
    want = {0: 1, 1: 2, 2: 2, 4: 0, 5: 0}  # up, up, stay, (3 passes the top), down, clamped at 0
    cur.update(torch.arange(6), coverage)
    for env, level in want.items():
        assert cur.levels[env].item() == level
    assert 0 <= cur.levels[3].item() < 3  # a random level
    # only the given envs move
    before = cur.levels.clone()
    cur.update(torch.tensor([1]), torch.tensor([0.1]))
    assert cur.levels.tolist() == before.tolist()[:1] + [before[1].item() - 1] + before.tolist()[2:]


def cubes():
    """Three cubes, complexity growing with the size: with 3 levels, cube i is level i."""
    scenes = []
    for i, size in enumerate([2.0, 4.0, 6.0]):
        m = trimesh.creation.box(extents=(size, size, size))
        m.apply_translation((0.0, 0.0, size / 2))
        scenes.append(scene_from_trimesh(m, f"cube{i}", num_samples=40_000))
    return scenes


def test_the_task_resets_envs_into_their_levels():
    scenes = cubes()
    areas = [scene_complexity(s) for s in scenes]
    for s, area in zip(scenes, areas):  # fine voxels x face area ~ the surface area (a voxel layer 1-2 thick)
        side = float(s.bounds[1, 0] - s.bounds[0, 0])
        exact = trimesh.creation.box(extents=(side, side, side)).area - side ** 2  # the bottom is not ground truth
        assert 0.8 * exact <= area <= 2.5 * exact
    assert areas == sorted(areas)
    env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=8, scenes=scenes,
                    sim={"res": 16, "obs_res": 16, "grid_res": 8}, env={"max_episode_length": 2},
                    curriculum={"enabled": True, "num_levels": 3, "max_init_level": 0, "promote_coverage": 0.0,
                                "demote_coverage": 0.0})
    cur = env.curriculum
    assert cur is not None and cur.order.tolist() == [0, 1, 2]
    assert env.sim.scene_ids.tolist() == [0] * 8  # level 0 = the smallest cube
    actions = torch.tensor([0.5, 0.0, 1.0, -0.5, 1.0]).repeat(8, 1)  # high above, never collides
    _, _, dones, extras = env.step(actions)
    _, _, dones, extras = env.step(actions)  # time-out: every env ends its episode, coverage >= 0 promotes
    assert dones.all()
    assert cur.levels.tolist() == [1] * 8 and env.sim.scene_ids.tolist() == [1] * 8
    assert extras["log"]["Curriculum/mean_level"].item() == 1.0
    eval_env = make_task("nbv_houses", actions={"mode": "box"}, scenes=scenes, eval_views=2,
                         sim={"res": 16, "obs_res": 16, "grid_res": 8}, curriculum={"enabled": True})
    assert eval_env.curriculum is None  # evaluation keeps env i on scene i


def test_the_levels_round_trip_through_a_state_dict():
    cur = make(num_envs=6)
    cur.levels.copy_(torch.tensor([0, 2, 1, 2, 0, 1]))
    same = make(num_envs=6, max_init_level=0)
    same.load_state_dict(cur.state_dict())
    assert same.levels.tolist() == [0, 2, 1, 2, 0, 1]
    more = make(num_envs=50, max_init_level=0)  # another env count: each env a saved env's level
    more.load_state_dict({"levels": torch.tensor([2, 1])})
    assert set(more.levels.tolist()) == {1, 2}
    fewer_levels = make(num_levels=2)  # levels past this pool's top clamp to it
    fewer_levels.load_state_dict(cur.state_dict())
    assert fewer_levels.levels.tolist() == [0, 1, 1, 1, 0, 1]


def test_a_resumed_run_restores_the_levels_and_an_older_checkpoint_keeps_the_start_levels(tmp_path):
    """The training checkpoint holds the envs' levels; loading it restores them and redraws each env's scene from its
    level. A checkpoint without them (written before they were saved) loads with the start levels."""
    scenes = cubes()

    def runner():
        env = make_task("nbv_houses", actions={"mode": "box"}, num_envs=8, scenes=scenes,
                        sim={"res": 16, "obs_res": 16, "grid_res": 8}, env={"max_episode_length": 2},
                        curriculum={"enabled": True, "num_levels": 3, "max_init_level": 0})
        cfg = RunnerCfg()
        cfg.policy.hidden_dims, cfg.policy.embed_dim = (32, 32), 32
        return NBVOnPolicyRunner(env, cfg.to_rsl(env.obs_groups), str(tmp_path), device="cpu")

    levels = [0, 1, 2, 2, 1, 0, 2, 1]
    first = runner()
    first.env.curriculum.levels.copy_(torch.tensor(levels))
    path = str(tmp_path / "model_1.pt")
    first.save(path)
    resumed = runner()
    assert resumed.env.curriculum.levels.tolist() == [0] * 8
    resumed.load(path)
    assert resumed.env.curriculum.levels.tolist() == levels and resumed.env.sim.scene_ids.tolist() == levels
    data = torch.load(path, weights_only=True)
    del data["curriculum_state_dict"]
    save_checkpoint(str(tmp_path / "old.pt"), data)
    old = runner()
    old.load(str(tmp_path / "old.pt"))
    assert old.env.curriculum.levels.tolist() == [0] * 8 and old.env.sim.scene_ids.tolist() == [0] * 8
