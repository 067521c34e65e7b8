"""The inputs of the policies and of ``evaluate`` are checked where they are given: a checkpoint on a task that acts
or observes otherwise, seeded baselines evaluated twice, evaluate's own arguments, baseline options, damaged
checkpoint infos, the load device, and the meshes and albedo of ``scene_from_trimesh``. Every error is one line naming
the input."""

import math
import os

import numpy as np
import pytest
import torch
import trimesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CKPT = os.path.join(ROOT, "checkpoints", "nbv_houses.pt")


pytestmark = pytest.mark.usefixtures("shared_scene_cache")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    from gennbv_warp.scenes import load_scenes

    d = tmp_path_factory.mktemp("meshes")
    block = trimesh.creation.box(extents=(6, 6, 5))
    block.apply_translation((0, 0, 2.5))
    block.export(d / "block.obj")
    return load_scenes(str(d), up="z")


@pytest.fixture(scope="module")
def policy():
    from gennbv_warp.policies.learned import LearnedPolicy

    return LearnedPolicy.from_checkpoint(CKPT)


def one_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text, text
    return text


# 1. a checkpoint refuses a task whose actions or camera mean something else ---------------------------------------


def _task(scenes, policy, **overrides):
    from gennbv_warp.tasks import make_task

    return make_task(policy.task_name, scenes=scenes, eval_views=2, cfg=policy.task_cfg, **overrides)


@pytest.mark.parametrize("overrides, field", [
    ({"actions": {"mode": "box"}}, "actions.mode"),
    ({"actions": {"orbit_step": 0.5}}, "actions.orbit_step"),
    ({"sim": {"move_waypoints": 1}}, "sim.move_waypoints"),
    ({"sim": {"res": 16}}, "sim.res"),  # the same obs shapes (obs_res 64) through a 16² camera
])
def test_a_checkpoint_refuses_a_task_that_acts_or_observes_otherwise(scenes, policy, overrides, field):
    from gennbv_warp.checkpoint import CheckpointMismatchError
    from gennbv_warp.evaluate import evaluate

    env = _task(scenes, policy, **overrides)
    with pytest.raises(CheckpointMismatchError, match=field.replace(".", r"\.")) as err:
        evaluate(env, policy, 2, progress=False)
    assert "cfg=policy.task_cfg" in one_line(err) and "trained with" in one_line(err)


def test_a_task_with_other_observation_shapes_is_refused_in_one_line(policy):
    """An env without a task cfg (a stand-in) is checked by its observation shapes and action count: each
    difference named, in one line."""
    from gennbv_warp.checkpoint import CheckpointMismatchError

    class StandIn:
        num_actions = 4

        def get_observations(self):
            shapes = {g: [1, *s] for g, s in policy.obs_shapes.items()}
            shapes["grid"][-1] += 1
            return {g: torch.zeros(s) for g, s in shapes.items()}

    with pytest.raises(CheckpointMismatchError, match=r"observation 'grid' shape: .*num_actions: .* 5 vs .* 4") as err:
        policy.reset(StandIn())
    assert "cfg=policy.task_cfg" in one_line(err)


def test_a_box_frame_eval_task_is_refused_and_the_checkpoints_own_task_runs(scenes, policy):
    from gennbv_warp.checkpoint import CheckpointMismatchError
    from gennbv_warp.evaluate import build_eval_task, evaluate

    with pytest.raises(CheckpointMismatchError, match=r"actions\.mode: trained with 'orbit', the task has 'box'"):
        evaluate(build_eval_task(scenes, views=2), policy, 2, progress=False)
    env = build_eval_task(scenes, 2, task=policy.task_name, task_cfg=policy.task_cfg)
    assert evaluate(env, policy, 2, progress=False).curves.shape == (1, 2)


def test_a_missions_grown_margins_are_not_a_mismatch(scenes, policy):
    """A mission grows orbit_gap / orbit_clearance and the collision sphere for its standoff (mission.run)."""
    from gennbv_warp.mission.run import orbit_margins
    from gennbv_warp.tasks import get_task_cfg

    trained = get_task_cfg(policy.task_name, policy.task_cfg)
    env = _task(scenes, policy, actions=orbit_margins(trained.actions, 0.3), sim={"collision_radius": 0.8})
    env.reset()
    policy.reset(env)


# 2. a seeded baseline evaluated twice gives the same numbers -------------------------------------------------------


@pytest.mark.filterwarnings("ignore:.*cannot hold a hemisphere")
@pytest.mark.parametrize("name, kw", [("random", {"seed": 0}), ("random_hemisphere", {"seed": 3}),
                                      ("info_gain", {"candidates": 4, "seed": 1}),
                                      ("greedy", {"candidates": 2, "seed": 2})])
def test_a_seeded_baseline_evaluated_twice_gives_the_same_numbers(scenes, name, kw):
    from gennbv_warp.evaluate import build_eval_task, evaluate
    from gennbv_warp.policies import make_policy

    env = build_eval_task(scenes, 3, episodes=2, res=16)
    pol = make_policy(name, **kw)
    first, second = (evaluate(env, pol, 3, progress=False) for _ in range(2))
    fresh = evaluate(env, make_policy(name, **kw), 3, progress=False)  # what one evaluation gave before
    np.testing.assert_array_equal(first.scan_curves, second.scan_curves)
    np.testing.assert_array_equal(first.scan_curves, fresh.scan_curves)


# 3. evaluate's own arguments ----------------------------------------------------------------------------------------


def test_evaluate_refuses_a_training_task(scenes):
    from gennbv_warp.evaluate import evaluate
    from gennbv_warp.policies import make_policy
    from gennbv_warp.tasks import make_task

    env = make_task("nbv_houses", num_envs=1, scenes=scenes, sim={"res": 16, "obs_res": 16})
    for views in (None, 2):
        with pytest.raises(ValueError, match="training task") as err:
            evaluate(env, make_policy("random"), views, progress=False)
        one_line(err)


@pytest.mark.parametrize("kw, name", [({"views": 0}, "views"), ({"views": -2}, "views"),
                                      ({"accuracy_voxel": 0.0}, "accuracy_voxel"),
                                      ({"accuracy_voxel": -1.0}, "accuracy_voxel"),
                                      ({"accuracy_voxel": math.nan}, "accuracy_voxel"),
                                      ({"accuracy_voxel": math.inf}, "accuracy_voxel")])
def test_evaluate_refuses_a_bad_view_budget_or_accuracy_voxel(scenes, kw, name):
    from gennbv_warp.evaluate import build_eval_task, evaluate
    from gennbv_warp.policies import make_policy

    env = build_eval_task(scenes, 2, res=16)
    with pytest.raises(ValueError, match=f"evaluate: {name} must be") as err:
        evaluate(env, make_policy("random"), progress=False, **kw)
    one_line(err)


# 4. baseline options -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, kw, option", [
    ("random_hemisphere", {"radius": math.nan}, "radius"),
    ("random_hemisphere", {"radius": -1.0}, "radius"),
    ("random_hemisphere", {"standoff": math.nan}, "standoff"),
    ("random_hemisphere", {"retries": 0}, "retries"),
    ("random", {"retries": 0}, "retries"),
    ("uniform_hemisphere", {"views": -3}, "views"),
    ("uniform_hemisphere", {"views": 0}, "views"),
    ("uniform_hemisphere", {"radius": math.inf}, "radius"),
    ("greedy", {"candidates": 0}, "candidates"),
    ("greedy_orbit", {"candidates": 2.5}, "candidates"),
    ("info_gain", {"candidates": 1}, "candidates"),
    ("info_gain", {"standoff": -0.1}, "standoff"),
    ("info_gain", {"travel_cost": math.nan}, "travel_cost"),
    ("orbit", {"views": 0}, "views"),
    ("orbit", {"standoff": math.nan}, "standoff"),
])
def test_a_bad_baseline_option_is_refused_by_its_constructor(name, kw, option):
    from gennbv_warp.policies import make_policy

    with pytest.raises(ValueError, match=f"{option} must be") as err:
        make_policy(name, **kw)
    assert one_line(err).startswith(name)


def test_valid_baseline_options_still_build():
    from gennbv_warp.policies import make_policy

    assert make_policy("random_hemisphere", radius=9, standoff=0).radius == 9.0
    assert make_policy("uniform_hemisphere", views=np.int64(12)).views == 12
    assert make_policy("greedy", candidates=1, res=None).candidates == 1


# 5. checkpoint infos and the load device ---------------------------------------------------------------------------


def _damaged(tmp_path, **infos):
    from gennbv_warp.checkpoint import load_checkpoint

    data = load_checkpoint(CKPT)
    data["infos"] = {**data["infos"], **infos}
    for key, value in infos.items():
        if value is None:
            del data["infos"][key]
    path = str(tmp_path / "damaged.pt")
    torch.save(data, path)
    return path


def test_a_checkpoint_without_train_cfg_names_the_file_and_the_field(tmp_path):
    from gennbv_warp.checkpoint import CheckpointError
    from gennbv_warp.policies.learned import LearnedPolicy

    path = _damaged(tmp_path, train_cfg=None)
    with pytest.raises(CheckpointError, match="train_cfg") as err:
        LearnedPolicy.from_checkpoint(path)
    assert path in one_line(err)


def test_an_unknown_obs_dtype_is_refused(tmp_path):
    from gennbv_warp.checkpoint import CheckpointError
    from gennbv_warp.policies.learned import LearnedPolicy

    path = _damaged(tmp_path, obs_dtypes={"grid": "int8", "frames": "float32", "poses": "float32"})
    with pytest.raises(CheckpointError, match="obs_dtypes.*int8") as err:
        LearnedPolicy.from_checkpoint(path)
    assert path in one_line(err)


def test_loading_onto_cuda_without_cuda_says_so(monkeypatch):
    from gennbv_warp.checkpoint import CheckpointError
    from gennbv_warp.policies.learned import LearnedPolicy

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(CheckpointError, match="CUDA is not available") as err:
        LearnedPolicy.from_checkpoint(CKPT, device="cuda")
    assert "not a readable checkpoint" not in one_line(err)


# 6. scene_from_trimesh ---------------------------------------------------------------------------------------------


def test_scene_from_trimesh_refuses_non_finite_vertices_and_albedo_outside_0_1():
    from gennbv_warp.scenes.ground_truth import scene_from_trimesh
    from gennbv_warp.scenes.readers import SceneError

    box = trimesh.creation.box(extents=(2, 2, 2))
    broken = trimesh.Trimesh(box.vertices.copy(), box.faces, process=False)
    broken.vertices[0, 1] = np.nan
    with pytest.raises(SceneError, match="vertices are NaN or infinite") as err:
        scene_from_trimesh(broken, "broken", num_samples=100)
    one_line(err)
    for value in (np.nan, 5.0, -0.1):
        albedo = np.full(len(box.faces), 0.5, np.float32)
        albedo[3] = value
        with pytest.raises(SceneError, match=r"face_albedo must be in \[0, 1\]") as err:
            scene_from_trimesh(box, "box", face_albedo=albedo, num_samples=100)
        one_line(err)
    assert scene_from_trimesh(box, "box", face_albedo=np.ones(len(box.faces)), num_samples=100).name == "box"
