"""The simulator's inputs: ``SimCfg.validate`` refuses every field it cannot use with one line (and the command lines
show the same rule as ``sim.<field>=<value>``), a ``torch.device`` is taken, the simulator keeps its own copy of the
config, a non-finite waypoint collides, and ``reset`` refuses bad ids or values before it changes any env."""

import math
import re

import numpy as np
import pytest
import torch
import trimesh

from gennbv_warp.cli import UsageError, check_settings
from gennbv_warp.pool import ScenePool
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.sim_config import SimCfg, SimCfgError
from gennbv_warp.simulator import Simulator
from gennbv_warp.tasks import RunnerCfg, get_task_cfg
from gennbv_warp.tasks.config import apply_overrides

NAN = float("nan")


@pytest.fixture(scope="module")
def pool():
    box = trimesh.creation.box(extents=(4.0, 4.0, 4.0)).apply_translation((0.0, 0.0, 2.0))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=2.0).apply_translation((0.0, 0.0, 2.0))
    return ScenePool([scene_from_trimesh(m, f"s{i}", num_samples=2000) for i, m in enumerate((box, ball))])


def small(**kw):
    return SimCfg(res=8, obs_res=8, grid_res=10, **kw)


# (field, value, the rule named): each was taken silently (coverage 0, every move colliding) or failed deep in Warp
REFUSED = [
    ("far", -1.0, "> 0"), ("far", 0.0, "> 0"), ("far", NAN, "a finite number"),
    ("c_occ", -20, "> 0"), ("c_occ", 0, "> 0"), ("c_free", 1, "< 0"), ("c_free", -0.5, "an int"),
    ("l_max", 0, "> floor(logit(occ_threshold) / logodds_unit) = 0"),
    ("grid_lo", (NAN, 0.0, 0.0), "3 finite numbers"), ("pose_lo", (0.0, NAN, 0.0), "3 finite numbers"),
    ("initial_pose", (0.0, 0.0, NAN, 0.0, 0.0), "5 finite numbers"),
    ("logodds_unit", -0.05, "> 0"), ("logodds_unit", 0.0, "> 0"),
    ("pose_hi", (-20.0, 10.0, 10.0), ">= pose_lo"), ("pose_hi", (10.0, 10.0, 0.2), "at z >= collision_radius"),
    ("collision_radius", NAN, "a finite number"),
    ("res", 16.0, "an int"), ("num_frames", 2.0, "an int"), ("reject_colliding", "False", "True or False"),
    ("grid_lo", (-10.0, -10.0), "3 finite numbers"), ("pose_hi", (10.0, 10.0), "3 finite numbers"),
    ("initial_pose", (0.0, 0.0, 5.0), "5 finite numbers"), ("fov_deg", NAN, "a finite number"),
    ("ambient", 2.0, "in [0, 1]"), ("integrate_res", 8.5, "an int or None"),
    ("occ_threshold", 0.3, "in [0.5, 1)"), ("grid_res", 1025, "<= 1024"),
]


@pytest.mark.parametrize("field, value, rule", REFUSED)
def test_validate_names_the_field_its_value_and_the_rule(field, value, rule):
    SimCfg().validate()
    cfg = SimCfg(**{field: value})
    with pytest.raises(SimCfgError, match=re.escape(f"SimCfg.{field} must be {rule}")) as err:
        cfg.validate()
    assert isinstance(err.value, ValueError) and "\n" not in str(err.value)
    assert (err.value.field, err.value.rule.startswith(rule)) == (field, True)
    assert repr(value) in str(err.value)


def test_l_min_l_max_zero_is_refused_and_c_free_zero_passes():
    with pytest.raises(ValueError, match="SimCfg.l_max"):
        SimCfg(l_min=0, l_max=0).validate()
    SimCfg(c_free=0, l_min=0).validate()  # no free-space carving: a mode of its own (test_kernels_coverage)
    with pytest.raises(ValueError, match=re.escape("l_max must be > floor(logit(occ_threshold) / logodds_unit) = 91")):
        SimCfg(occ_threshold=0.99, l_max=90).validate()  # no cell could ever pass the threshold


@pytest.mark.parametrize("item, shown", [
    ("sim.far=-1", "sim.far=-1.0: must be > 0"),
    ("sim.far=nan", "sim.far=nan: must be a finite number"),
    ("sim.logodds_unit=0", "sim.logodds_unit=0"),
    ("sim.pose_hi=[-20,10,10]", "sim.pose_hi=[-20, 10, 10]: must be >= pose_lo"),
    ("sim.c_free=1", "sim.c_free=1: must be < 0"),
    ("sim.l_max=0", "sim.l_max=0: must be > floor(logit(occ_threshold)"),
    ("sim.res=0", "sim.res=0: must be >= 1"),
])
def test_the_command_lines_show_simcfgs_rule_as_a_setting(item, shown):
    task_cfg, runner_cfg = get_task_cfg("nbv_houses"), RunnerCfg()
    task_cfg.env.num_envs = 2
    apply_overrides(task_cfg, runner_cfg, [item])
    with pytest.raises(UsageError, match=re.escape(shown)):
        check_settings(task_cfg, runner_cfg)


def test_a_torch_device_is_taken(pool):
    dev = torch.device("cpu")
    sim = Simulator([pool.scenes[0]], 2, small(), device=dev)
    assert sim.torch_device == dev and str(ScenePool([pool.scenes[0]], dev).device) == "cpu"


def test_the_simulator_keeps_its_own_copy_of_the_config(pool):
    cfg = small()
    a = Simulator(pool, 2, cfg)
    cfg.res, cfg.coverage_metric = 16, "scanned"
    b = Simulator(pool, 2, cfg)
    assert (a.cfg.res, a.cfg.coverage_metric, a.cfg is cfg) == (8, "occupancy", False)
    assert a.coverage is a.occupancy_coverage and tuple(a.depth.shape) == (2, 8, 8)
    b.load_state(a, [0, 1])  # res differs now: the images stay, the rest is copied
    assert torch.equal(b.log_odds, a.log_odds)


@pytest.mark.parametrize("pieces", [8, 1])
@pytest.mark.parametrize("reject", [True, False])
def test_a_non_finite_waypoint_collides_and_the_camera_stays(pool, pieces, reject):
    sim = Simulator(pool, 2, small(move_waypoints=2, reject_colliding=reject, collision_pieces=pieces))
    start = torch.tensor([[0.0, 8.0, 3.0, 0.0, 0.0]] * 2)
    sim.reset(scene_ids=0, poses=start)
    inside = torch.tensor([[0.0, 0.0, 2.0, 0.0, 0.0]] * 2)  # the box's centre
    via = torch.full((2, 2, 3), NAN)
    via[1, 0] = torch.tensor([0.0, 7.0, 3.0])
    via[1, 1, 2] = math.inf
    for _ in range(2):  # the flags collide_pieces raises are cleared for the next step
        sim.step(inside, via=via)
        assert sim.collided.tolist() == [1, 1]
        assert torch.equal(sim.poses, start)
    clear = torch.tensor([[0.0, 6.0, 3.0, 0.0, 0.0]] * 2)
    sim.step(clear, via=torch.tensor([[[0.0, 7.5, 3.0], [0.0, 7.0, 3.0]]] * 2))
    assert sim.collided.tolist() == [0, 0] and torch.equal(sim.poses, clear)


@pytest.fixture()
def four(pool):
    return Simulator(pool, 4, small())


@pytest.mark.parametrize("args, named", [
    ((torch.tensor([True, False]),), "env_ids as a bool mask must have 4 entries"),
    (([1.7],), "env_ids must be integer env indices or a bool mask, got dtype torch.float32"),
    ((torch.tensor([[0, 1]]),), "env_ids must be 1-D"),
    (([4],), "env_ids must be in [0, 4), got 4..4"),  # host values; a device tensor: the assert below
    ((np.array([-1, 2]),), "env_ids must be in [0, 4), got -1..2"),
])
def test_reset_refuses_bad_env_ids(four, args, named):
    with pytest.raises(ValueError, match=re.escape(named)):
        four.reset(*args)


def test_device_env_ids_out_of_range_stop_at_an_assert_on_the_device(four):
    """env ids in a tensor on the simulator's device are checked there, without a wait (an assert, a RuntimeError on
    the CPU): -1 would otherwise index env 3 and reset it silently."""
    four.reset(scene_ids=[0, 1, 0, 1])
    before = four.scene_ids.clone()
    for bad in ([-1], [0, 4]):
        with pytest.raises(RuntimeError):
            four.reset(torch.tensor(bad), scene_ids=0)
    assert torch.equal(four.scene_ids, before)
    four.reset(torch.tensor([3]), scene_ids=0)
    assert four.scene_ids.tolist() == [0, 1, 0, 0]


def test_reset_refuses_fractional_scene_ids(four):
    with pytest.raises(ValueError, match="scene_ids must be integer scene indices"):
        four.reset([0], scene_ids=1.5)
    four.reset(torch.tensor([False, True, False, True]), scene_ids=1)
    assert four.scene_ids.tolist() == [0, 1, 0, 1]


@pytest.mark.parametrize("bad", [dict(poses=[0.0, 0.0, 5.0]), dict(translation=[1.0, 2.0]),
                                 dict(yaw=[0.1, 0.2]), dict(scene_ids=[1, 0])])
def test_a_refused_reset_changes_no_env(four, bad):
    four.reset(scene_ids=[0, 1, 0, 1])
    before = {k: getattr(four, k).clone() for k in ("scene_ids", "env_yaw", "env_scale", "env_translation", "poses",
                                                    "log_odds", "gt_count", "coverage")}
    with pytest.raises(ValueError, match="does not broadcast|scene_ids"):
        four.reset([0], **{"scene_ids": 1, "yaw": 0.7, **bad})
    for key, value in before.items():
        assert torch.equal(getattr(four, key), value), key
    four.reset([0], scene_ids=1, yaw=0.7, poses=[0.0, 0.0, 5.0, -1.5, 0.0])
    assert four.scene_ids[0] == 1 and np.isclose(float(four.env_yaw[0]), 0.7)
