"""The frame ring (gennbv_warp.frame_ring): the last K frames newest first, against a list of the frames written."""

import math

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from gennbv_warp.frame_ring import FrameRing
from gennbv_warp.scenes import scene_from_trimesh
from gennbv_warp.simulator import SimCfg, Simulator


@pytest.mark.parametrize("k,c", [(1, 1), (2, 1), (3, 1), (4, 3)])
def test_ring_slots_hold_the_last_k_frames(k, c):
    """Write frame t (every value t) into the slot ``advance`` gives, for 3 K steps: ``frames_into`` gives frames t,
    t - 1, ... (0 before the first), and each frame is written once, into one slot."""
    n, h = 2, 3
    buf = wp.zeros((n, k * c, h, h), dtype=wp.float32)
    ring = FrameRing(buf, k, c)
    out = torch.full((n, k * c, h, h), -1.0)
    for t in range(1, 3 * k + 2):
        before = ring.buffer.clone()
        e = ring.advance()
        ring.buffer[:, ring.first(e):ring.first(e) + c] = t
        assert torch.count_nonzero(ring.buffer != before) == n * c * h * h  # one frame written, nothing moved
        torch.testing.assert_close(ring.slot_view(e), torch.full((n, c, h, h), float(t)))
        want = torch.tensor([max(t - a, 0) for a in range(k) for _ in range(c)], dtype=torch.float32)
        assert ring.frames_into(out) is out
        torch.testing.assert_close(out[1, :, 2, 0], want, rtol=0, atol=0)
    other = FrameRing(wp.zeros((n, k * c, h, h), dtype=wp.float32), k, c)
    other.load(ring, torch.tensor([1, 0]))  # the frames of env 1, then env 0, wherever the ring stands
    torch.testing.assert_close(other.frames_into(torch.empty_like(out)), out[[1, 0]], rtol=0, atol=0)


def look_at(p, target=(0.0, 0.0, 1.5)):
    d = np.asarray(target) - p
    return [*p, math.atan2(d[2], math.hypot(d[0], d[1])), math.atan2(d[1], d[0])]


def poses_at(t):
    a = 0.7 * t
    return torch.tensor([look_at(np.array([9 * math.cos(a), 9 * math.sin(a), 3 + t % 3])),
                         look_at(np.array([-8 * math.sin(a), 8 * math.cos(a), 5.0]))], dtype=torch.float32)


@pytest.mark.parametrize("res,obs,color,graph", [(16, 16, "gray", False), (24, 16, "gray", True),
                                                  (16, 16, "rgb", True), (32, 16, "rgb", False)])
def test_simulator_frames_are_the_last_views(res, obs, color, graph):
    """Over 8 steps with K = 3 and a reset of env 1 at step 5 (images in the frames, or downsampled; grey or RGB;
    launched or replayed as graphs on the CPU), slot k of ``frames`` (and of ``frames_into``) is the newest frame k
    steps ago (zero before the env's reset), and ``gray`` / ``rgb`` are the newest image; ``load_state`` carries the
    frames over into a simulator whose ring stands elsewhere."""
    box = trimesh.creation.box(extents=(4.0, 3.0, 3.0))
    box.apply_translation((0.0, 0.0, 1.5))
    cfg = SimCfg(res=res, obs_res=obs, num_frames=3, color=color)
    sim = Simulator([scene_from_trimesh(box, "box", num_samples=2000)], 2, cfg)
    if graph:
        sim.capture_graph()
    ch = 3 if color == "rgb" else 1
    sim.reset(poses=poses_at(0))
    history = [sim.frames[:, :ch].clone()]
    for t in range(1, 9):
        if t == 5:  # the ring then stands at slot 2
            sim.reset(env_ids=[1], poses=poses_at(t)[1:])
            history = [torch.stack([h[0], torch.zeros_like(h[1])]) for h in history]
            history[-1][1] = sim.frames[1, :ch]
        sim.step(poses_at(t))
        history.append(sim.frames[:, :ch].clone())
        for a in range(3):
            want = history[-1 - a] if a < len(history) else torch.zeros_like(history[0])
            torch.testing.assert_close(sim.frames[:, a * ch:(a + 1) * ch], want, rtol=0, atol=0)
        assert torch.count_nonzero(history[-1]) > 0 and not torch.equal(history[-1], history[-2])
        if res == obs:
            newest = sim.rgb if color == "rgb" else sim.gray[:, None]
            torch.testing.assert_close(newest, history[-1], rtol=0, atol=0)
        out = torch.empty_like(sim.frames)
        assert sim.frames_into(out) is out and torch.equal(out, sim.frames)
    other = Simulator(sim.pool, 2, cfg)
    other.step(poses_at(1))  # its newest entry differs from sim's
    other.load_state(sim, [1, 0])
    torch.testing.assert_close(other.frames, sim.frames[[1, 0]], rtol=0, atol=0)
    sim.step(poses_at(9))
    other.step(poses_at(9)[[1, 0]])
    torch.testing.assert_close(other.frames, sim.frames[[1, 0]], rtol=0, atol=0)
