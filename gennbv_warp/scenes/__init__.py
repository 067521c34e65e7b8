"""Scenes: procedural houses, mesh loaders, ground truth and the on-disk cache.

>>> from gennbv_warp.scenes import load_scenes
>>> train = load_scenes("houses-train", count=64)        # procedural, cached under $GENNBV_CACHE
>>> mine = load_scenes("~/data/Houses3K", count=50)       # a folder of OBJ/PLY/STL/OFF/GLB/GLTF/USD files
"""

from .cache import cache_dir
from .export import EXPORT_FORMATS, export_scene
from .fitting import DEFAULT_FIT, fit_mesh, fit_transform
from .ground_truth import fine_lattice, grid_surface_voxels, sample_surface, scene_from_trimesh
from .houses import DETAILS, FOOTPRINTS, ROOFS, build_house, make_house
from .layouts import dataset_layout, find_mesh_files
from .loaders import load_mesh, load_scenes
from .readers import SUPPORTED_FORMATS, SceneError, guess_up, read_mesh
from .scene import Scene
from .shapes import SHAPES, build_shape, make_shape
from .splits import SPLITS, house_scene

__all__ = [
    "Scene",
    "SceneError",
    "SPLITS",
    "SUPPORTED_FORMATS",
    "EXPORT_FORMATS",
    "DEFAULT_FIT",
    "FOOTPRINTS",
    "ROOFS",
    "DETAILS",
    "SHAPES",
    "make_house",
    "build_house",
    "make_shape",
    "build_shape",
    "house_scene",
    "read_mesh",
    "guess_up",
    "fit_transform",
    "fit_mesh",
    "load_mesh",
    "load_scenes",
    "export_scene",
    "dataset_layout",
    "find_mesh_files",
    "scene_from_trimesh",
    "sample_surface",
    "grid_surface_voxels",
    "fine_lattice",
    "cache_dir",
]
