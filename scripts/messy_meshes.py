#!/usr/bin/env python
"""Write held-out houses as *messy* mesh files, the way real building meshes come: a stand-in for them (none is in
the repo or reachable offline), to test the loader and the policy on what the procedural splits never show.

Each ``houses-test`` house (seeded) is written as one GLB file (``--format obj``: OBJ) with: its faces split into one
geometry per connected part (multi-part), ``--holes`` of its faces deleted (non-watertight), ``--flips`` of them with
reversed winding (inconsistent normals), grey face colours from its albedo, in centimetres, y-up (glTF's convention;
OBJ has no up-axis field, and with the flipped faces the loader's guess can fail: load those with ``up="y"``), and
moved off the origin. ``load_scenes(OUT)`` then fits them back into the 15 x 15 x 8 m box. Their ground truth is
sampled from the files alone, so it also holds the faces buried inside other parts, which no camera can see: expect
lower coverage than on the clean houses.

    PYTHONPATH=. python scripts/messy_meshes.py OUT [--num 20] [--holes 0.05] [--flips 0.2] [--seed 0]
    python -m gennbv_warp.evaluate --policies uniform_hemisphere --checkpoint checkpoints/nbv_houses.pt \\
        --scenes OUT --views 30
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import trimesh

from gennbv_warp.scenes import make_house
from gennbv_warp.scenes.splits import split_seeds

Z_UP_TO_Y_UP = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64)  # (x, y, z) -> (x, z, -y)


def messy_scene(mesh: trimesh.Trimesh, albedo: np.ndarray, rng: np.random.Generator, holes: float,
                flips: float) -> trimesh.Scene:
    """A trimesh Scene of the house's connected parts (each a geometry) with holes, flipped faces, cm, y-up."""
    faces = np.asarray(mesh.faces)
    keep = rng.random(len(faces)) >= holes
    flip = rng.random(len(faces)) < flips
    faces = np.where(flip[:, None], faces[:, ::-1], faces)
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(faces))
    offset = rng.uniform(-50.0, 50.0, 3)  # metres, before the unit change
    vertices = (np.asarray(mesh.vertices) + offset) @ Z_UP_TO_Y_UP.T * 100.0
    grey = np.clip(np.round(albedo * 255), 0, 255).astype(np.uint8)
    scene = trimesh.Scene()
    for part in np.unique(labels):
        sel = (labels == part) & keep
        if not sel.any():
            continue
        # three vertices of its own per face (glTF stores colours per vertex: shared ones would blend the faces')
        tri = vertices[faces[sel]].reshape(-1, 3)
        colors = np.column_stack([grey[sel]] * 3 + [np.full(sel.sum(), 255, np.uint8)])
        geom = trimesh.Trimesh(tri, np.arange(len(tri)).reshape(-1, 3), face_colors=colors, process=False)
        scene.add_geometry(geom, geom_name=f"part_{part:03d}")
    return scene


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--num", type=int, default=20, help="houses (the first of houses-test)")
    p.add_argument("--holes", type=float, default=0.05, help="fraction of faces deleted")
    p.add_argument("--flips", type=float, default=0.2, help="fraction of faces with reversed winding")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", choices=("glb", "obj"), default="glb")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for i, house_seed in enumerate(split_seeds("houses-test", args.num)):
        rng = np.random.default_rng([args.seed, i])
        mesh, albedo = make_house(int(house_seed))
        scene = messy_scene(mesh, albedo, rng, args.holes, args.flips)
        path = args.out / f"messy_{i:03d}.{args.format}"
        scene.export(str(path))
        print(f"{path}: {len(scene.geometry)} parts, {sum(len(g.faces) for g in scene.geometry.values())} faces")
    return 0


if __name__ == "__main__":
    sys.exit(main())
