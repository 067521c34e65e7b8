"""Weighted scene mixtures: the spec's parsing and one-line errors, loading, and the reset draw's frequencies against
the weights (chi-square with fixed seeds; the same test rejects a wrong weighting), in the sampler and in the task."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.stats import chisquare

from gennbv_warp.scenes import SceneError, scene_from_trimesh
from gennbv_warp.tasks import make_task
from gennbv_warp.tasks.mixture import MixtureSampler, SceneMixture, as_mixture, load_mixture, parse_mixture


def test_parse_normalises_weights():
    names, weights = zip(*parse_mixture("houses-train:0.4,structures-train:0.3,shapes-test:0.6"))
    assert names == ("houses-train", "structures-train", "shapes-test")
    assert weights == pytest.approx([0.4 / 1.3, 0.3 / 1.3, 0.6 / 1.3])
    assert parse_mixture("houses-train:3, structures-train:1") == [("houses-train", 0.75), ("structures-train", 0.25)]
    assert parse_mixture("houses-test") == [("houses-test", 1.0)]


def test_parse_folder_entries(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    assert parse_mixture(f"{folder}:1,houses-train:1") == [(str(folder), 0.5), ("houses-train", 0.5)]
    assert parse_mixture(str(folder)) == [(str(folder), 1.0)]


@pytest.mark.parametrize("spec, why", [
    ("houses-train:0.5,nope-train:0.5", "'nope-train' is not a split name"),
    ("houses-train:abc", "weight 'abc' of 'houses-train' is not a number"),
    ("houses-train:0,structures-train:1", "weight '0' of 'houses-train' must be a finite number > 0"),
    ("houses-train:-1,structures-train:1", "must be a finite number > 0"),
    ("houses-train:inf,structures-train:1", "must be a finite number > 0"),
    ("houses-train:1,structures-train", "entry 'structures-train' has no weight"),
    ("houses-train:1,houses-train:2", "'houses-train' is listed twice"),
    ("houses-train:1,:2", "an entry has no name"),
    ("houses-train:0.5,", "an entry is empty (a comma too many?)"),
    ("/no/such/folder", "'/no/such/folder' is not a split name"),
])
def test_parse_errors_are_one_line(spec, why):
    with pytest.raises(SceneError, match="scene mixture") as err:
        parse_mixture(spec)
    assert why in str(err.value) and "\n" not in str(err.value)


def test_load_mixture_keeps_sources():
    mix = load_mixture("shapes-test:3,structures-test:1", count=2, num_samples=2000, cache=False, progress=False)
    assert [s.name for s in mix] == ["shapes-test/000000", "shapes-test/000001", "structures-test/000000",
                                     "structures-test/000001"]
    assert mix.source.tolist() == [0, 0, 1, 1] and mix.weights.tolist() == [0.75, 0.25]
    assert mix.scene_probs().tolist() == [0.375, 0.375, 0.125, 0.125]
    plain = as_mixture(mix.scenes)
    assert len(plain) == 4 and plain.weights.tolist() == [1.0] and np.allclose(plain.scene_probs(), 0.25)


def _fake_mixture(source, weights):
    return SceneMixture([None] * len(source), np.asarray(source), np.asarray(weights, np.float64),
                        [f"s{k}" for k in range(len(weights))])


def test_sampler_frequencies_follow_the_weights():
    mix = _fake_mixture([0, 0, 0, 1, 1, 1, 1, 1, 2, 2], [0.5, 0.3, 0.2])
    draws = MixtureSampler(mix, "cpu")(40_000, torch.Generator().manual_seed(0)).numpy()
    per_scene = np.bincount(draws, minlength=10)
    want = 40_000 * np.array([0.5 / 3] * 3 + [0.3 / 5] * 5 + [0.2 / 2] * 2)
    assert chisquare(per_scene, want).pvalue > 1e-3
    per_source = np.bincount(mix.source[draws], minlength=3)
    assert chisquare(per_source, 40_000 * mix.weights).pvalue > 1e-3
    assert chisquare(per_source, 40_000 * np.array([0.3, 0.5, 0.2])).pvalue < 1e-6  # the test can tell weightings
    assert chisquare(per_scene, np.full(10, 4_000.0)).pvalue < 1e-6  # ... and a uniform draw over the pool


def test_one_source_draws_every_scene_uniformly():
    draws = MixtureSampler(_fake_mixture([0] * 6, [1.0]), "cpu")(12_000, torch.Generator().manual_seed(0)).numpy()
    per_scene = np.bincount(draws, minlength=7)
    assert per_scene[6] == 0 and chisquare(per_scene[:6], np.full(6, 2_000.0)).pvalue > 1e-3  # the last one too


def _cube(size, name):
    m = trimesh.creation.box(extents=(size, size, size))
    m.apply_translation((0.0, 0.0, size / 2))
    return scene_from_trimesh(m, name, num_samples=5_000)


def test_task_resets_draw_scenes_by_the_weights():
    scenes = [_cube(s, f"cube{i}") for i, s in enumerate([2.0, 3.0, 4.0, 5.0])]
    mix = SceneMixture(scenes, np.array([0, 1, 1, 1]), np.array([0.7, 0.3]), ["a", "b"])
    env = make_task("nbv_houses", num_envs=64, scenes=mix, sim={"res": 8, "obs_res": 8, "grid_res": 8})
    assert env.scenes == scenes and env.mixture is mix
    counts = np.zeros(2)
    for _ in range(25):
        env.reset_idx(torch.arange(64), log=False)
        counts += np.bincount(mix.source[env.sim.scene_ids.numpy()], minlength=2)
    assert chisquare(counts, counts.sum() * mix.weights).pvalue > 1e-3
    assert chisquare(counts, counts.sum() * np.array([0.25, 0.75])).pvalue < 1e-6  # not uniform over the pool
