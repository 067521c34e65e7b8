"""A rerun recording of a short episode, read back through rerun's own chunk reader."""

import numpy as np
import pytest
import torch
import trimesh

from gennbv_warp.replay import ReplayRecorder, camera_axes


def test_camera_axes_rdf():
    # looking straight down with yaw 0: forward -z, right = (sin 0, -cos 0, 0) = -y
    axes = camera_axes(np.array([0, 0, 9, -np.pi / 2, 0.0]))
    np.testing.assert_allclose(axes[:, 2], [0, 0, -1], atol=1e-7)
    np.testing.assert_allclose(axes[:, 0], [0, -1, 0], atol=1e-7)
    np.testing.assert_allclose(axes.T @ axes, np.eye(3), atol=1e-7)
    assert np.linalg.det(axes) == pytest.approx(1.0)  # a rotation


def test_rrd_has_entities_and_view_timeline(tmp_path):
    import rerun as rr

    from gennbv_warp.scenes import scene_from_trimesh
    from gennbv_warp.simulator import SimCfg, Simulator

    mesh = trimesh.creation.box(extents=(6, 6, 5))
    mesh.apply_translation((0, 0, 2.5))
    scene = scene_from_trimesh(mesh, "block", num_samples=2000)
    sim = Simulator([scene], 3, SimCfg(res=16, obs_res=16, reject_colliding=True, store_hits=True))
    path = tmp_path / "episode.rrd"
    rec = ReplayRecorder(sim, [scene], env_ids=[0, 2], path=str(path))
    rec.log_view(0)
    poses = torch.tensor([[8.0, 0.0, 4.0, -0.3, np.pi], [0.0, 8.0, 4.0, -0.3, -np.pi / 2], [-8.0, 0.0, 4.0, -0.3, 0.0]])
    for v in range(1, 3):
        sim.step(poses)
        rec.log_view(v)
        poses[:, 2] += 1.0
    rec.close()
    del rec

    chunks = list(rr.chunk.RrdReader(str(path)).stream().collect().stream())
    by_entity: dict[str, set] = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, set()).update(c.timeline_names)
    for n in (0, 2):
        root = f"/env_{n}"
        assert f"{root}/mesh" in by_entity  # static
        for e in ("camera", "camera/depth", "camera/gray", "trajectory", "occupancy/occupied", "occupancy/free",
                  "scan"):
            assert "view" in by_entity.get(f"{root}/{e}", set()), (e, sorted(by_entity))
        assert "view" in by_entity[f"/curves/{root.strip('/')}/coverage"]
    assert not any(e.startswith("/env_1") for e in by_entity)  # only the envs asked for
    # the camera entity holds both the transform and the pinhole; the scalars hold the simulator's coverage
    cam = [c for c in chunks if c.entity_path == "/env_0/camera"]
    cols = " ".join(" ".join(c.to_record_batch().schema.names) for c in cam)
    assert "Transform3D" in cols and "Pinhole" in cols
    for name, ref in (("coverage", sim.occupancy_coverage), ("scanned_coverage", sim.scanned_coverage)):
        cov = [c for c in chunks if c.entity_path == f"/curves/env_0/{name}"]
        values = np.concatenate([np.concatenate(c.to_record_batch().column(
            [i for i, nm in enumerate(c.to_record_batch().schema.names) if "Scalars" in nm][0]).to_pylist())
            for c in cov])
        assert len(values) == 3 and values[-1] == pytest.approx(float(ref[0]), abs=1e-6), name
