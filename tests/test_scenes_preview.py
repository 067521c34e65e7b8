"""Preview renders: the z-buffer shows, at every pixel, the face a ray cast along the view hits first (a brute-force
Moller-Trumbore reference), so faces hidden inside other bodies (a wing's top inside its roof) never show."""

import numpy as np
import pytest

from gennbv_warp.scenes import build_house
from gennbv_warp.scenes.preview import contact_sheet, fit_view, rasterize, render, sheet_path


def _first_hit(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """[R] index of the nearest triangle each ray (origins [R, 3], one direction) hits, -1 for none."""
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    p = np.cross(direction, e2)
    det = np.einsum("fk,fk->f", e1, p)
    out = np.full(len(origins), -1)
    for s in range(0, len(origins), 64):
        o = origins[s:s + 64, None, :]
        t0 = o - a[None]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.einsum("rfk,fk->rf", t0, p) / det
            q = np.cross(t0, e1[None])
            v = (q @ direction) / det
            t = np.einsum("rfk,fk->rf", q, e2) / det
        hit = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        t = np.where(hit, t, np.inf)
        best = t.argmin(1)
        out[s:s + 64] = np.where(np.isfinite(t.min(1)), best, -1)
    return out


@pytest.mark.parametrize("seed, elev, azim", [(1_000_004, 28.0, -58.0), (1_000_001, 60.0, 130.0)])
def test_zbuffer_matches_ray_casting(seed, elev, azim):
    h = build_house(seed)
    v, f = np.asarray(h.mesh.vertices), np.asarray(h.mesh.faces)
    view = fit_view(v, elev, azim, 40)
    ids = rasterize(v, f, view)
    assert np.array_equal(rasterize(v, f, view, chunk=997), ids)  # many chunks: the same image
    j, i = np.meshgrid(np.arange(40), np.arange(40))
    x = view.centre[0] + (j + 0.5 - 20) * view.pixel
    y = view.centre[1] - (i + 0.5 - 20) * view.pixel
    origins = x.reshape(-1, 1) * view.right + y.reshape(-1, 1) * view.up + 100.0 * view.eye
    ref = _first_hit(v, f, origins, -view.eye).reshape(40, 40)
    assert (ref >= 0).mean() > 0.3  # the house fills the view
    assert (ids == ref).mean() > 0.99  # pixel centres on a shared edge may go either way
    assert np.array_equal(ids >= 0, ref >= 0) or ((ids >= 0) != (ref >= 0)).mean() < 0.005


def test_buried_faces_never_show():
    for seed in (1_000_001, 1_000_004):
        h = build_house(seed)
        img, ids, _ = render(h.mesh.vertices, h.mesh.faces, h.albedo, size=160)
        buried = h.assembly.burial.exclude  # e.g. the top of each wing, inside its roof
        assert buried.sum() > 50 and (ids >= 0).mean() > 0.25
        assert not buried[ids[ids >= 0]].any()
        assert img.shape == (160, 160) and np.all((img >= 0) & (img <= 1)) and np.all(img[ids < 0] == 1.0)


def test_sheet_path_rule(tmp_path):
    """What ``contact_sheet`` writes for an ``out``: the folder rule, the .png default, any suffix matplotlib writes."""
    (tmp_path / "folder").mkdir()
    assert sheet_path(tmp_path / "folder") == str(tmp_path / "folder" / "scenes.png")
    assert sheet_path(f"{tmp_path}/new/") == str(tmp_path / "new" / "scenes.png")
    assert sheet_path(tmp_path / "sheet") == str(tmp_path / "sheet.png")
    for name in ("a.png", "a.PDF", "a.svg", "a.jpg"):
        assert sheet_path(tmp_path / name) == str(tmp_path / name)
    for name in ("a.txt", "v1.0", "a.tar.gz"):
        with pytest.raises(ValueError, match="is not an image format matplotlib can write .supported: .*png"):
            sheet_path(tmp_path / name)
    (tmp_path / "folder" / "scenes.png").mkdir()
    with pytest.raises(ValueError, match="scenes.png is a folder"):
        sheet_path(tmp_path / "folder")


def test_contact_sheet_checks_cols_and_out_before_rendering(tmp_path):
    never_drawn = [object()]  # not a Scene: drawing it would fail differently
    for cols in (0, -1):
        with pytest.raises(ValueError, match=f"cols={cols}: must be >= 1"):
            contact_sheet(never_drawn, tmp_path / "a.png", cols=cols)
    with pytest.raises(ValueError, match="'.txt' is not an image format"):
        contact_sheet(never_drawn, tmp_path / "a.txt")
    assert not any(tmp_path.iterdir())
