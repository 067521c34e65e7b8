"""Tests written against hand-made mutants of the task, the curriculum, the metrics, the evaluation and the baselines
that the rest of the suite let through: each checks documented behaviour against an independent reference (a
hand-computed value, a numpy formula, a brute-force search)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.tasks import CurriculumCfg, SceneCurriculum

from test_task import scenes, task  # noqa: F401  (scenes: the module's fixture of three boxes)


def _wrap_np(a):
    return np.remainder(a + np.pi, 2 * np.pi) - np.pi


# --- the task's action maps -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["box", "orbit"])
def test_actions_to_poses_clamps_out_of_range_actions(scenes, mode):
    """actions_to_poses documents "actions [N, 5] in [-1, 1] (clamped)": a direct caller's out-of-range action maps
    to the pose of the clamped action, never outside the action box."""
    env = task(scenes, num_envs=3, eval_views=4, actions={"mode": mode})
    env.reset()
    a = torch.tensor([[3.0, -2.0, 1.5, -4.0, 2.5], [-1.7, 1.2, -3.0, 2.0, -1.01], [0.2, -0.3, 5.0, 0.1, -6.0]])
    np.testing.assert_allclose(env.actions_to_poses(a).numpy(), env.actions_to_poses(a.clamp(-1, 1)).numpy(),
                               atol=1e-6)
    if mode == "box":  # the box corners, by hand
        lo, hi = env.action_lo.numpy(), env.action_hi.numpy()
        want = lo + (np.clip(a.numpy(), -1, 1) + 1) / 2 * (hi - lo)
        np.testing.assert_allclose(env.actions_to_poses(a).numpy(), want, atol=1e-5)


def _orbit_env(scenes, aim_span):
    env = task(scenes, num_envs=3, eval_views=4, actions={"mode": "orbit", "aim_span": aim_span})
    env.reset()
    # beside the buildings: every move the frame asks for is reachable (no roof rule, no box clamp)
    env.sim.reset(torch.arange(3), poses=torch.tensor([[8.0, 1.0, 2.0, 0.0, math.pi]]).repeat(3, 1))
    return env


def test_orbit_yaw_is_wrapped_onto_the_yaw_range(scenes):
    """a_4 turns the heading from looking at the aim point by a_4 x aim_span[1], "wrapped onto the yaw range": the
    yaw lies in [-pi, pi) and equals the aim heading plus the offset modulo 2 pi (reference: atan2 of the aim
    direction, numpy's wrap)."""
    env = _orbit_env(scenes, (math.pi / 4, 3.0))
    g = torch.Generator().manual_seed(4)
    for _ in range(4):
        a = torch.rand(3, 5, generator=g) * 2 - 1
        a[:, 1] = torch.rand(3, generator=g) * 0.4 - 0.9
        a[:, 4] = torch.where(a[:, 4] >= 0, 0.9 + 0.1 * a[:, 4], -0.9 + 0.1 * a[:, 4])  # offsets near +-3 rad
        poses = env.actions_to_poses(a).numpy()
        yaw = poses[:, 4]
        assert np.all(yaw >= -np.pi - 1e-6) and np.all(yaw < np.pi + 1e-6), yaw
        d = env.aim_points.numpy() - poses[:, :3]
        aim_yaw = np.arctan2(d[:, 1], d[:, 0])
        np.testing.assert_allclose(_wrap_np(yaw - aim_yaw - a[:, 4].numpy() * 3.0), 0.0, atol=1e-5)


def test_orbit_inverse_with_unequal_aim_spans(scenes):
    """poses_to_actions inverts actions_to_poses in the orbit frame for reachable moves also when the pitch and yaw
    aim spans differ (a_3 is the pitch offset / aim_span[0], a_4 the yaw offset / aim_span[1])."""
    env = _orbit_env(scenes, (0.3, 1.2))
    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 5, generator=g) * 1.6 - 0.8
    a[:, 1] = torch.rand(3, generator=g) * 0.4 - 0.9
    poses = env.actions_to_poses(a)
    np.testing.assert_allclose(env.poses_to_actions(poses).numpy(), a.numpy(), atol=1e-4)
    # and the pitch offset itself is a_3 x aim_span[0] from looking at the aim point
    d = env.aim_points.numpy() - poses[:, :3].numpy()
    pitch0 = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
    np.testing.assert_allclose(poses[:, 3].numpy() - pitch0, 0.3 * a[:, 3].numpy(), atol=1e-5)


# --- the curriculum ---------------------------------------------------------------------------------------------------

def test_curriculum_promotes_at_exactly_the_promotion_coverage_and_keeps_the_demotion_coverage():
    """The module docstring: an env moves up "if its final coverage reached promote_coverage" (>=) and down "if it
    stayed below demote_coverage" (<): both boundaries exactly (values exact in float32)."""
    cfg = CurriculumCfg(enabled=True, num_levels=3, max_init_level=0, promote_coverage=0.75, demote_coverage=0.25)
    cur = SceneCurriculum([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], cfg, 4, "cpu", torch.Generator().manual_seed(0))
    cur.levels[:] = torch.tensor([0, 1, 1, 2])
    cur.update(torch.arange(4), torch.tensor([0.75, 0.25, 0.7499, 0.2499]))
    assert cur.levels.tolist() == [1, 1, 1, 1]


# --- the metrics ------------------------------------------------------------------------------------------------------

def test_mean_auc_is_the_mean_not_a_trapezoid_on_a_curved_curve():
    """Mean AUC is curve.mean() over the V views (module docstring); on a linear curve a trapezoid rule agrees with
    it, so a saturating, non-linear curve is needed to tell them apart (hand-computed)."""
    from gennbv_warp import metrics

    assert metrics.mean_auc(np.array([0.0, 0.0, 0.9])) == pytest.approx(0.3)  # trapezoid: 0.225
    assert metrics.mean_auc(np.array([0.6, 0.9, 0.9, 0.9])) == pytest.approx(3.3 / 4)  # trapezoid: 0.85
    t = torch.tensor([[0.2, 0.8, 0.9, 1.0], [0.0, 0.1, 0.1, 0.7]])
    torch.testing.assert_close(metrics.mean_auc(t), torch.tensor([2.9 / 4, 0.9 / 4]))
    assert metrics.mean_auc(np.array([0.4])) == pytest.approx(0.4)  # one view: its coverage


# --- evaluate(): curves, FCR, collisions and the scanned cloud --------------------------------------------------------

class _ScriptedPolicy:
    """Flies fixed actions (the task's box frame) and records what ``evaluate`` should see: the simulator's hits
    and coverages at every call (after the previous view; the first call sees the reset view)."""

    name = "scripted"
    task_frame = True

    def __init__(self, actions):
        self.actions = actions
        self.seen = []

    def reset(self, env):
        self.v = 0

    def act(self, env, obs):
        sim = env.sim
        self.seen.append((sim.hits.clone(), (sim.depth < float(sim.cfg.far)).clone(), sim.occupancy_coverage.clone(),
                          sim.scanned_coverage.clone(), sim.collided.clone()))
        a = self.actions[self.v]
        self.v += 1
        return env.actions_to_poses(a)


def _reference_accuracy_cm(hits, valid, translation, yaw, scale, gt, voxel):
    """Brute force: the valid hits moved into the scene frame, voxel centroids by a dict, then the two-way mean
    nearest distance by a full distance matrix."""
    p = hits[valid].double().numpy()
    if len(p) == 0:
        return float("nan")
    c, s = math.cos(yaw), math.sin(yaw)
    q = (p - translation) / scale
    q = np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], 1)
    cells = {}
    for pt in q:
        cells.setdefault(tuple(np.floor(pt / voxel).astype(int)), []).append(pt)
    cloud = np.array([np.mean(v, 0) for v in cells.values()])
    d = np.linalg.norm(cloud[:, None] - np.asarray(gt, np.float64)[None], axis=-1)
    return 100.0 * 0.5 * (d.min(1).mean() + d.min(0).mean()) * scale


def test_evaluate_curves_fcr_collisions_and_the_scan_of_the_reset_view(scenes):
    """evaluate() against the simulator's own values read around each view: curves[:, v] is the occupancy CR after
    view v (the FCR the last one), the scanned curve beside it, rejected moves are counted, and the accuracy is the
    chamfer distance of the voxelised cloud of every view's valid hits, the reset view included (brute force). The
    first view looks straight up (no hits), the second collides in env 0 (the camera stays), the third looks down at
    the box from the side, so the top-down reset view's hits change the cloud."""
    from gennbv_warp import evaluate as E

    env = task(scenes[:2], num_envs=2, eval_views=3, sim={"res": 32, "grid_res": 24})  # the two CRs differ here
    up = torch.tensor([[0.5, 0.5, 0.6, 1.0, 0.0], [-0.5, 0.5, 0.6, 1.0, 0.0]])  # pitch +90 degrees: the sky
    into = torch.tensor([[0.0, 0.0, -0.6, 1.0, 0.0], [0.5, 0.5, 0.6, 1.0, 0.0]])  # env 0 flies into its box
    side = torch.tensor([[0.5, 0.0, 1.0, -0.5, 1.0], [0.5, 0.0, 1.0, -0.5, 1.0]])  # x = 4.7 m, z = 9.45 m, 45 deg down
    pol = _ScriptedPolicy([up, into, side])
    r = E.evaluate(env, pol, progress=False, accuracy_voxel=0.25)
    sim = env.sim
    after = [s[2:] for s in pol.seen[1:]] + [(sim.occupancy_coverage, sim.scanned_coverage, sim.collided)]
    np.testing.assert_allclose(r.curves, torch.stack([a[0] for a in after], 1).numpy(), atol=1e-6)
    np.testing.assert_allclose(r.scan_curves, torch.stack([a[1] for a in after], 1).numpy(), atol=1e-6)
    assert np.abs(r.curves - r.scan_curves).max() > 1e-3  # so a swap of the two would show
    rows = r.per_scene()
    for s in range(2):
        assert rows[s]["final_coverage"] == pytest.approx(float(sim.occupancy_coverage[s]), abs=1e-6)
        assert rows[s]["auc"] == pytest.approx(float(np.mean(r.curves[s])), abs=1e-6)
    assert r.collisions.tolist() == [float(sum(bool(a[2][n]) for a in after)) for n in range(2)]
    assert r.collisions[0] >= 1
    for n in range(2):
        hits = torch.cat([pol.seen[v][0][n].reshape(-1, 3) for v in range(3)] + [sim.hits[n].reshape(-1, 3)])
        valid = torch.cat([pol.seen[v][1][n].reshape(-1) for v in range(3)] + [(sim.depth[n] < sim.cfg.far).reshape(-1)])
        args = (sim.env_translation[n].double().numpy(), float(sim.env_yaw[n]), float(sim.env_scale[n]),
                scenes[n].surface_points, 0.25)
        want = _reference_accuracy_cm(hits, valid, *args)
        assert r.accuracy_cm[n] == pytest.approx(want, rel=1e-6)
        k = pol.seen[0][0][n].numel() // 3  # the reset view's pixels come first
        without_reset = _reference_accuracy_cm(hits[k:], valid[k:], *args)
        assert abs(without_reset - want) > 1e-3 * want  # the reset view matters here


# --- the uniform hemisphere's schedule --------------------------------------------------------------------------------

@pytest.mark.parametrize("top_first", [True, False])
def test_uniform_hemisphere_schedule_written_out_by_hand(top_first):
    """The paper's 30 views: 5 rings x 6 azimuths, rings 17.5 degrees apart over [10, 80] (from the top down with
    top_first, else from the bottom up), each ring walked the other way round from the one before and every other
    ring offset by half an azimuth step (30 degrees): the whole visiting order written out in degrees."""
    from gennbv_warp.policies.baselines import uniform_hemisphere_schedule

    rings = [80.0, 62.5, 45.0, 27.5, 10.0] if top_first else [10.0, 27.5, 45.0, 62.5, 80.0]
    even = [0.0, 60.0, 120.0, 180.0, 240.0, 300.0]
    odd = [330.0, 270.0, 210.0, 150.0, 90.0, 30.0]
    want_el = np.repeat(rings, 6)
    want_az = np.concatenate([even if r % 2 == 0 else odd for r in range(5)])
    el, az = uniform_hemisphere_schedule(30, top_first=top_first)
    np.testing.assert_allclose(np.degrees(el.double().numpy()), want_el, atol=1e-4)
    np.testing.assert_allclose(np.degrees(np.remainder(az.double().numpy(), 2 * np.pi)), want_az, atol=1e-4)
    # 7 views: round(sqrt(35 / 6)) = 2 rings of 4 azimuths, the last ring cut short
    el, az = uniform_hemisphere_schedule(7, top_first=top_first)
    two = [80.0, 10.0] if top_first else [10.0, 80.0]
    np.testing.assert_allclose(np.degrees(el.double().numpy()), [two[0]] * 4 + [two[1]] * 3, atol=1e-4)
    np.testing.assert_allclose(np.degrees(np.remainder(az.double().numpy(), 2 * np.pi)),
                               [0.0, 90.0, 180.0, 270.0, 315.0, 225.0, 135.0], atol=1e-4)


# --- terminations and the action-bound cap ----------------------------------------------------------------------------

def test_a_collision_on_the_last_step_is_a_termination_not_a_time_out(scenes):
    """With send_timeouts, time_outs marks the episodes cut by the time limit only: an env that collides on the step
    that also reaches max_episode_length terminated (no bootstrapping), the others timed out."""
    env = task(scenes, env={"max_episode_length": 3, "send_timeouts": True})
    env.reset()
    env.episode_length_buf = torch.full((4,), env.max_episode_length - 1, dtype=torch.long)
    a = torch.tensor([0.5, 0.0, 1.0, -0.5, 1.0]).repeat(4, 1)
    a[1] = torch.tensor([0.0, 0.0, -0.5, 0.0, 0.0])  # into the box at the centre
    _, _, dones, extras = env.step(a)
    assert dones.tolist() == [True] * 4
    assert extras["time_outs"].tolist() == [True, False, True, True]


def test_the_action_bound_penalty_caps_each_excess_at_action_excess_max(scenes):
    """_reward_action_bound: sum_i min(max(|a_i| - 1, 0), ACTION_EXCESS_MAX)^2, so a huge finite action costs at
    most 9 a dimension (hand-computed), and the reward stays finite."""
    from gennbv_warp.tasks.nbv_houses import ACTION_EXCESS_MAX

    assert ACTION_EXCESS_MAX == 3.0
    env = task(scenes, rewards={"scales": {"coverage": 0.0, "action_bound": -0.5, "step": 0.0}})
    env.reset()
    a = torch.tensor([0.5, 0.0, 1.0, -0.5, 1.0]).repeat(4, 1)
    a[0, 0] = 50.0  # excess 49, capped at 3: 9
    a[1, 3], a[1, 4] = -1e30, 3.5  # 9 + 2.5^2
    a[2, 2] = 4.0  # exactly at the cap: 9
    _, rew, _, _ = env.step(a)
    torch.testing.assert_close(rew, torch.tensor([-0.5 * 9.0, -0.5 * (9.0 + 6.25), -0.5 * 9.0, 0.0]))


# --- off-centre footprints: the orbit frame's aim points and the hemisphere centres -----------------------------------

@pytest.fixture(scope="module")
def off_centre():
    m = trimesh.creation.box(extents=(3.0, 2.0, 4.0))
    m.apply_translation((2.0, -1.5, 2.0))  # footprint centre (2, -1.5), off the scene origin
    return scene_from_trimesh(m, "off", num_samples=3000), np.asarray(m.vertices, np.float64)


def _world_vertex_centres(vertices, yaw, scale, trans):
    """The mean of the box's 8 vertices moved by world = t + s Rz(yaw) p: the world footprint centre (x, y)."""
    out = []
    for y, s, t in zip(yaw, scale, trans):
        c, si = math.cos(y), math.sin(y)
        p = vertices * s
        w = np.stack([c * p[:, 0] - si * p[:, 1], si * p[:, 0] + c * p[:, 1], p[:, 2]], 1) + t
        out.append(w.mean(0)[:2])
    return np.array(out)


def _placed(off_centre, mode):
    scene, verts = off_centre
    env = task([scene], num_envs=3, eval_views=3, actions={"mode": mode})
    yaw, scale = torch.tensor([0.7, -2.0, 2.5]), torch.tensor([1.0, 0.9, 0.8])
    trans = torch.tensor([[0.5, -0.5, 0.0], [-1.0, 0.3, 0.0], [1.0, 1.0, 0.0]])
    env.sim.reset(torch.arange(3), scene_ids=torch.zeros(3, dtype=torch.int32), yaw=yaw, scale=scale,
                  translation=trans)
    return env, _world_vertex_centres(verts, yaw.tolist(), scale.tolist(), trans.numpy())


def test_orbit_aim_points_follow_an_off_centre_footprint_under_the_env_yaw(off_centre):
    """The aim point is the scene's footprint centre moved by the env's placement (rotated by its yaw, scaled,
    translated) at aim_height x the scaled height: reference, the mean of the placed box's vertices."""
    env, want = _placed(off_centre, "orbit")
    env._update_orbit_frame(torch.arange(3))
    np.testing.assert_allclose(env.aim_points[:, :2].numpy(), want, atol=1e-4)
    np.testing.assert_allclose(env.aim_points[:, 2].numpy(),
                               env.cfg.actions.aim_height * 4.0 * np.array([1.0, 0.9, 0.8]), atol=1e-5)


def test_hemisphere_centres_follow_an_off_centre_footprint_under_the_env_yaw(off_centre):
    """baselines.scene_centers: the world position of each env's scene footprint centre on the ground (the env's
    transform applied): reference, the mean of the placed box's vertices, at z = 0."""
    from gennbv_warp.policies.baselines import scene_centers

    env, want = _placed(off_centre, "box")
    c = scene_centers(env.sim).numpy()
    np.testing.assert_allclose(c[:, :2], want, atol=1e-4)
    np.testing.assert_allclose(c[:, 2], 0.0, atol=1e-6)


# --- EvalResult's means -----------------------------------------------------------------------------------------------

def test_eval_result_means_skip_scenes_without_an_accuracy():
    """EvalResult.mean: the mean over scenes of the per-scene means, the accuracy over the scenes where it is defined
    (NaN where nothing was scanned); per scene, NaN accuracies of its episodes are skipped too (hand-computed)."""
    from gennbv_warp.evaluate import EvalResult

    curves = np.array([[0.2, 0.4, 0.6], [0.1, 0.1, 0.4], [0.0, 0.5, 0.5]])
    r = EvalResult(policy="p", checkpoint=None, views=3, scene_names=["a", "b"], env_scene=np.array([0, 1, 1]),
                   curves=curves, scan_curves=curves, surface_coverage=np.array([0.5, 0.2, 0.4]),
                   accuracy_cm=np.array([np.nan, 4.0, np.nan]), collisions=np.array([0.0, 1.0, 3.0]))
    rows = r.per_scene()
    assert math.isnan(rows[0]["accuracy_cm"]) and rows[1]["accuracy_cm"] == pytest.approx(4.0)
    m = r.mean()
    assert m["accuracy_cm"] == pytest.approx(4.0)
    assert m["auc"] == pytest.approx(0.5 * (0.4 + 0.5 * (0.2 + 1.0 / 3)))
    assert m["final_coverage"] == pytest.approx(0.5 * (0.6 + 0.45))
    assert m["collisions"] == pytest.approx(0.5 * (0.0 + 2.0))


# --- the teacher's candidates -----------------------------------------------------------------------------------------

def test_teacher_candidates_and_labels_stay_in_the_action_box(scenes):
    """The perturbed candidates are clamped to [-1, 1] (the module docstring's actions), so a label never asks the
    actor's mean for an action outside the box; the executed action is candidate 0, unperturbed."""
    from gennbv_warp.tasks.teacher import TEACHER_COLUMNS

    env = task(scenes, teacher={"envs": 3, "candidates": 8, "sigma": 2.0, "res": 16})
    env.reset()
    g = torch.Generator().manual_seed(2)
    for _ in range(2):
        actions = env.sanitize_actions(torch.rand(4, 5, generator=g) * 2.0 - 1.0).clone()
        out = torch.zeros(4, TEACHER_COLUMNS)
        env.teacher.label(actions, out)
        cand = env.teacher.candidates
        torch.testing.assert_close(cand[:, 0], actions[:3])
        assert float(cand.abs().max()) <= 1.0 and float(out[:3, :5].abs().max()) <= 1.0
        assert bool((cand[:, 1:].abs() == 1.0).any())  # sigma 2: the clamp was needed
        torch.testing.assert_close(out[:3, 7:], out[:3, :5] - actions[:3])
        env.step(actions)
