"""Evaluation metrics of GenNBV (Sec. 4.1): the coverage curve, Mean AUC, FCR and the chamfer accuracy.

- **Coverage curve** of an episode with a budget of V views: ``curve[v]`` is the coverage ratio (the paper's CR, a
  fraction in [0, 1]) after the (v+1)-th chosen view, v = 0..V-1. The fixed first view rendered by ``reset`` is not a
  chosen view, but what it saw stays in the grid, so it counts towards every entry.
- **Mean AUC**: the mean of the curve over the fixed budget, ``curve.mean()`` (the area under the curve of CR against
  the view index, divided by V).
- **FCR** (final coverage ratio): ``curve[-1]``.
- **Accuracy (cm)**: the symmetric chamfer distance between the scanned points S and the ground-truth surface samples
  G (``Scene.surface_points``, in the scene frame), not squared::

      accuracy_cm = 100 * 0.5 * ( mean_{p in S} min_{q in G} |p - q|  +  mean_{q in G} min_{p in S} |q - p| )

  S is every valid hit (``depth < far``) of every view of the episode, the reset view included, moved into the scene
  frame by the inverse env transform, then voxel-downsampled (centroid of the hits in each cubic voxel of edge
  ``voxel`` metres, 5 cm by default, on a lattice anchored at the scene origin). Distances are Euclidean, found with
  scipy's ``cKDTree``, and multiplied by the env's scale so that they are world metres (scale is 1 in evaluation).
  The first term measures how close the scan lies to the true surface; the second grows with the unscanned part of
  the surface, so partial coverage is penalised. With no scanned point the accuracy is NaN.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

# Voxel keys pack (env, i, j, k) into one int64: 16 bits per lattice axis (offset so that negative indices fit),
# the env index above them.
_AXIS_BITS = 16
_AXIS_OFFSET = 1 << (_AXIS_BITS - 1)
_MAX_ENVS = 1 << (63 - 3 * _AXIS_BITS)


def mean_auc(curve):
    """Mean AUC of coverage curves ``[..., V]`` (fractions): the mean over the last axis, shape ``[...]``."""
    return curve.mean(-1)


def final_coverage(curve):
    """FCR of coverage curves ``[..., V]``: the last entry, shape ``[...]``."""
    return curve[..., -1]


def merge_voxels(keys: np.ndarray, sums: np.ndarray, counts: np.ndarray):
    """Sum the point sums [P, 3] and counts [P] of the rows that share a voxel key ([P] or [P, 3] ints): returns
    (the unique keys, sorted, their sums [M, 3], their counts [M]); a centroid is sums / counts."""
    uniq, inverse = np.unique(keys, axis=0 if keys.ndim > 1 else None, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = len(uniq)
    merged = np.stack([np.bincount(inverse, weights=sums[:, a], minlength=m) for a in range(3)], 1)
    return uniq, merged, np.bincount(inverse, weights=counts, minlength=m).astype(np.int64)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """Centroids [M, 3] of the points [P, 3] falling into each occupied cubic voxel of edge ``voxel`` (metres) of the
    lattice anchored at the origin. Order: sorted by voxel key."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros((0, 3), np.float64)
    _, sums, counts = merge_voxels(np.floor(points / voxel).astype(np.int64), points, np.ones(len(points)))
    return sums / counts[:, None]


def chamfer_accuracy(scan: np.ndarray, gt: np.ndarray, gt_tree: cKDTree | None = None) -> float:
    """Symmetric chamfer distance (metres, not squared) ``0.5 * (mean_S min_G |p-q| + mean_G min_S |q-p|)`` between
    the point sets ``scan`` [P, 3] and ``gt`` [Q, 3]. NaN if ``scan`` is empty. ``gt_tree`` may pass a prebuilt
    ``cKDTree(gt)``."""
    scan = np.asarray(scan, dtype=np.float64).reshape(-1, 3)
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 3)
    if len(scan) == 0 or len(gt) == 0:
        return float("nan")
    gt_tree = cKDTree(gt) if gt_tree is None else gt_tree
    d_scan, _ = gt_tree.query(scan, k=1, workers=-1)
    d_gt, _ = cKDTree(scan).query(gt, k=1, workers=-1)
    return 0.5 * (float(d_scan.mean()) + float(d_gt.mean()))


def chamfer_accuracy_cm(scan: np.ndarray, gt: np.ndarray, gt_tree: cKDTree | None = None) -> float:
    """:func:`chamfer_accuracy` in centimetres."""
    return 100.0 * chamfer_accuracy(scan, gt, gt_tree)


def world_to_scene(points: np.ndarray, translation, yaw, scale) -> np.ndarray:
    """Inverse of the env transform ``world = t + s * Rz(yaw) * p_scene`` for points [P, 3] (metres); the
    transform is one ([3], scalars) or one per point ([P, 3], [P], [P])."""
    yaw = np.asarray(yaw, np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    q = np.asarray(points, np.float64) - np.asarray(translation, np.float64)
    q = q / np.asarray(scale, np.float64)[..., None]
    return np.stack([c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1], q[:, 2]], 1)


class ScanAccumulator:
    """The voxel-downsampled scanned point cloud of every env of an evaluation, gathered on the host.

    ``add(hits, valid)`` is called after each view (eval only, never inside the simulator step); it moves the valid
    hits into each env's scene frame and merges them into running per-voxel sums, so memory stays at one centroid per
    scanned voxel. ``points(n)`` returns env n's centroids [M, 3] (scene frame, metres).

    Args:
        translation: [N, 3] env translations t (metres); yaw: [N] env yaws (radians); scale: [N] env scales.
        voxel: downsampling voxel edge, metres (default 0.05).
    """

    def __init__(self, translation, yaw, scale, voxel: float = 0.05):
        self.translation = torch.as_tensor(translation, dtype=torch.float64).reshape(-1, 3).cpu().numpy()
        self.yaw = torch.as_tensor(yaw, dtype=torch.float64).reshape(-1).cpu().numpy()
        self.scale = torch.as_tensor(scale, dtype=torch.float64).reshape(-1).cpu().numpy()
        self.num_envs = len(self.yaw)
        if self.num_envs > _MAX_ENVS:
            raise ValueError(f"ScanAccumulator supports at most {_MAX_ENVS} envs, got {self.num_envs}")
        self.voxel = float(voxel)
        self._keys = np.zeros(0, np.int64)
        self._sums = np.zeros((0, 3), np.float64)
        self._counts = np.zeros(0, np.int64)

    def add(self, hits: torch.Tensor, valid: torch.Tensor) -> None:
        """Merge one view: ``hits`` [N, H, W, 3] world points (metres), ``valid`` [N, H, W] bool (``depth < far``)."""
        valid = valid.detach().cpu()
        env_t, rows, cols = torch.nonzero(valid, as_tuple=True)
        if len(env_t) == 0:
            return
        p = hits.detach().cpu()[env_t, rows, cols].to(torch.float64).numpy()
        env = env_t.numpy().astype(np.int64)
        q = world_to_scene(p, self.translation[env], self.yaw[env], self.scale[env])
        ijk = np.floor(q / self.voxel).astype(np.int64) + _AXIS_OFFSET
        if ijk.min() < 0 or ijk.max() >= (1 << _AXIS_BITS):
            keep = np.all((ijk >= 0) & (ijk < (1 << _AXIS_BITS)), axis=1)
            ijk, q, env = ijk[keep], q[keep], env[keep]
        keys = ijk[:, 0] | (ijk[:, 1] << _AXIS_BITS) | (ijk[:, 2] << (2 * _AXIS_BITS))
        keys = keys | (env << (3 * _AXIS_BITS))
        self._keys, self._sums, self._counts = merge_voxels(
            np.concatenate([self._keys, keys]), np.concatenate([self._sums, q], 0),
            np.concatenate([self._counts, np.ones(len(q), np.int64)]))

    def points(self, n: int) -> np.ndarray:
        """Env ``n``'s voxel centroids [M, 3], scene frame, metres."""
        lo = np.searchsorted(self._keys, np.int64(n) << (3 * _AXIS_BITS))
        hi = np.searchsorted(self._keys, np.int64(n + 1) << (3 * _AXIS_BITS))
        return self._sums[lo:hi] / self._counts[lo:hi, None]

    def num_points(self) -> np.ndarray:
        """[N] int64: scanned voxels per env."""
        env = self._keys >> (3 * _AXIS_BITS)
        return np.bincount(env, minlength=self.num_envs).astype(np.int64)

    def accuracy_cm(self, surface_points, env_scenes, on_env=None) -> np.ndarray:
        """[N] float64 chamfer accuracy (cm, world units) of every env against its scene's ground truth.

        Args:
            surface_points: a sequence of [Q, 3] arrays, one per scene (``Scene.surface_points``, scene frame).
            env_scenes: [N] scene index of each env.
            on_env: called (no arguments) after each env's query, e.g. to advance a progress bar.
        """
        env_scenes = np.asarray(env_scenes).reshape(-1)
        trees: dict[int, cKDTree] = {}
        out = np.full(self.num_envs, np.nan)
        for n in range(self.num_envs):  # host-side metric: one KD-tree query per env
            sid = int(env_scenes[n])
            if sid not in trees:
                trees[sid] = cKDTree(np.asarray(surface_points[sid], np.float64))
            out[n] = chamfer_accuracy_cm(self.points(n), trees[sid].data, trees[sid]) * float(self.scale[n])
            if on_env is not None:
                on_env()
        return out
