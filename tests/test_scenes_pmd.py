"""The .pmd reader against files written here byte by byte with struct (an independent writer of 0 A.D.'s layout)."""

import struct
import zipfile

import numpy as np
import pytest

from gennbv_warp.scenes.pmd import PMDError, read_pmd
from gennbv_warp.scenes.zeroad import DEFAULT_ZIP, MESH_DIR


def write_pmd(positions, normals, uvs, faces, blend_bones=None, blend_weights=None, bones=(), props=(), version=4):
    """The bytes of a .pmd: header, vertices (position, normal, S UV pairs, 4 bone indices, 4 weights), u16 faces,
    bind-pose bones (translation, quaternion), prop points (length-prefixed name, translation, quaternion, bone)."""
    v = len(positions)
    uvs = np.asarray(uvs, np.float32).reshape(v, -1, 2)
    assert version == 4 or uvs.shape[1] == 1
    blend_bones = np.full((v, 4), 0xFF) if blend_bones is None else blend_bones
    blend_weights = np.zeros((v, 4)) if blend_weights is None else blend_weights
    out = [struct.pack("<I", v) + (struct.pack("<I", uvs.shape[1]) if version == 4 else b"")]
    for i in range(v):
        out.append(struct.pack("<6f", *positions[i], *normals[i]))
        out.append(struct.pack(f"<{uvs.shape[1] * 2}f", *uvs[i].ravel()))
        out.append(struct.pack("<4B4f", *blend_bones[i], *blend_weights[i]))
    out += [struct.pack("<I", len(faces))] + [struct.pack("<3H", *f) for f in faces]
    out += [struct.pack("<I", len(bones))] + [struct.pack("<7f", *b) for b in bones]
    out.append(struct.pack("<I", len(props)))
    for name, t, r, bone in props:
        out.append(struct.pack("<I", len(name)) + name.encode() + struct.pack("<7fB", *t, *r, bone))
    body = b"".join(out)
    return b"PSMD" + struct.pack("<II", version, len(body)) + body


def _tetra(rng):
    pos = rng.normal(size=(4, 3)).astype(np.float32)
    nrm = rng.normal(size=(4, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0]])
    return pos, nrm, faces


def test_version4_with_uv_sets_bones_and_props_reads_back():
    rng = np.random.default_rng(0)
    pos, nrm, faces = _tetra(rng)
    uvs = rng.random((4, 2, 2)).astype(np.float32)
    bb = np.array([[0, 1, 0xFF, 0xFF], [1, 0xFF, 0xFF, 0xFF], [0, 0xFF, 0xFF, 0xFF], [1, 0, 0xFF, 0xFF]], np.uint8)
    bw = np.array([[0.25, 0.75, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [0.5, 0.5, 0, 0]], np.float32)
    bones = rng.normal(size=(2, 7)).astype(np.float32)
    props = [("root", (0, 0, 0), (0, 0, 0, 1), 0xFF), ("garrison_1", (1.5, 2.0, -3.0), (0.0, 0.6, 0.0, 0.8), 1)]
    m = read_pmd(write_pmd(pos, nrm, uvs, faces, bb, bw, bones, props, version=4), "t.pmd")
    assert m.version == 4
    np.testing.assert_array_equal(m.positions, pos)
    np.testing.assert_array_equal(m.normals, nrm)
    np.testing.assert_array_equal(m.uvs, uvs)
    np.testing.assert_array_equal(m.blend_bones, bb)
    np.testing.assert_array_equal(m.blend_weights, bw)
    np.testing.assert_array_equal(m.faces, faces)
    np.testing.assert_array_equal(m.bones, bones)
    assert [p[0] for p in m.prop_points] == ["root", "garrison_1"]
    np.testing.assert_allclose(m.prop_points[1][1], [1.5, 2.0, -3.0])
    np.testing.assert_allclose(m.prop_points[1][2], [0.0, 0.6, 0.0, 0.8], rtol=1e-6)
    assert m.prop_points[1][3] == 1


def test_version3_without_bones_or_props_has_one_uv_set():
    rng = np.random.default_rng(1)
    pos, nrm, faces = _tetra(rng)
    uvs = rng.random((4, 1, 2)).astype(np.float32)
    m = read_pmd(write_pmd(pos, nrm, uvs, faces, version=3))
    assert m.version == 3 and m.uvs.shape == (4, 1, 2)
    np.testing.assert_array_equal(m.uvs, uvs)
    np.testing.assert_array_equal(m.positions, pos)
    np.testing.assert_array_equal(m.faces, faces)
    assert m.bones.shape == (0, 7) and m.prop_points == ()
    assert (m.blend_bones == 0xFF).all()


def test_z_up_undoes_the_converters_swap_and_keeps_the_winding():
    # 0 A.D.'s COLLADA converter turns a right-handed z-up model into its left-handed y-up frame by swapping y, z
    tri = np.array([[0, 0, 1], [2, 0, 1], [0, 3, 1]], np.float64)  # counter-clockwise seen from +z
    normal = np.array([0.0, 0.0, 1.0])
    game = tri[:, [0, 2, 1]].astype(np.float32)
    m = read_pmd(write_pmd(game, np.tile(normal[[0, 2, 1]], (3, 1)), np.zeros((3, 1, 2)), [[0, 1, 2]]))
    pos, nrm = m.z_up()
    np.testing.assert_array_equal(pos, tri)
    np.testing.assert_array_equal(nrm, np.tile(normal, (3, 1)))
    f = m.faces[0]
    assert np.cross(pos[f[1]] - pos[f[0]], pos[f[2]] - pos[f[0]]) @ nrm[0] > 0


@pytest.mark.parametrize("mutate, message", [
    (lambda b: b"PSMX" + b[4:], "not a .pmd file"),
    (lambda b: b[:5], "shorter than the header"),
    (lambda b: b[:4] + struct.pack("<I", 2) + b[8:], "version 2 is not supported"),
    (lambda b: b[:4] + struct.pack("<I", 5) + b[8:], "version 5 is not supported"),
    (lambda b: b[:-10], "truncated"),
    (lambda b: b[:8] + struct.pack("<I", len(b)) + b[12:], "truncated"),
    (lambda b: b[:12] + struct.pack("<I", 10 ** 6) + b[16:], "truncated in the vertices"),
])
def test_bad_files_raise_errors_naming_the_file_and_reason(mutate, message):
    rng = np.random.default_rng(2)
    pos, nrm, faces = _tetra(rng)
    good = write_pmd(pos, nrm, np.zeros((4, 1, 2)), faces, props=[("root", (0, 0, 0), (0, 0, 0, 1), 0xFF)])
    read_pmd(good)
    with pytest.raises(PMDError, match=rf"^bad\.pmd: .*{message}"):
        read_pmd(mutate(good), "bad.pmd")


def test_face_index_out_of_range_and_nan_positions_are_errors():
    rng = np.random.default_rng(3)
    pos, nrm, faces = _tetra(rng)
    with pytest.raises(PMDError, match="face index 4 out of range"):
        read_pmd(write_pmd(pos, nrm, np.zeros((4, 1, 2)), [[0, 1, 4]]), "f.pmd")
    pos[2, 1] = np.nan
    with pytest.raises(PMDError, match="1 vertices are NaN"):
        read_pmd(write_pmd(pos, nrm, np.zeros((4, 1, 2)), faces), "n.pmd")


@pytest.mark.skipif(not DEFAULT_ZIP.is_file(), reason="0 A.D.'s public.zip (Debian's 0ad-data) is not installed")
def test_every_building_mesh_of_the_installed_game_reads():
    """Where the game is installed: every fourth structural mesh parses, and its winding agrees with its normals."""
    with zipfile.ZipFile(DEFAULT_ZIP) as zf:
        members = [n for n in zf.namelist() if n.startswith(MESH_DIR) and n.endswith(".pmd")]
        agree = []
        for name in members[::4]:
            m = read_pmd(zf.read(name), name)
            pos, nrm = m.z_up()
            tri = pos[m.faces]
            cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            agree.append(np.mean(np.einsum("ij,ij->i", cross, nrm[m.faces].sum(1)) > 0))
    assert len(members) > 500
    assert np.median(agree) > 0.99
