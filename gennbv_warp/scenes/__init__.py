"""Scenes: procedural houses, mesh loaders, ground truth and the on-disk cache."""

from .ground_truth import grid_surface_voxels, scene_from_trimesh
from .scene import Scene

__all__ = ["Scene", "scene_from_trimesh", "grid_surface_voxels"]
