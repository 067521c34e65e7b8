"""Geometric queries for pose samplers (baselines, greedy candidates): would a camera move collide?

The test is the simulator's own (``collision.move_hits``: the swept sphere, the pose box and the ground), so a pose that
passes here is never rejected by ``Simulator.step``.
"""

import warp as wp

from .collision import CollisionRule, move_hits
from .placement import EnvPlacement


@wp.kernel
def move_collides(
    mesh_ids: wp.array(dtype=wp.uint64),  # [S] one mesh per scene, scene frame
    placement: EnvPlacement,  # [N] the envs' scene placement
    query_env: wp.array(dtype=wp.int32),  # [M] env of each query
    start: wp.array(dtype=wp.vec3),  # [M] world start position, metres
    end: wp.array(dtype=wp.vec3),  # [M] world end position, metres
    rule: CollisionRule,  # the simulator's collision rule
    out: wp.array(dtype=wp.int32),  # [M] 1 if the move collides
):
    m = wp.tid()
    out[m] = move_hits(mesh_ids, placement, query_env[m], start[m], end[m], rule)
