"""The loader on hostile input: text encodings, random bytes, and (property-based) any vertex / face arrays written
as a mesh file either load into a valid Scene or raise SceneError with a one-line message naming the file."""

import json
import struct
import sys

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gennbv_warp.scenes import DEFAULT_FIT, SceneError, fine_lattice, load_mesh, load_scenes

TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n"
SAMPLES = 200


def test_latin1_comment_in_an_obj_loads(tmp_path):
    path = tmp_path / "cafe.obj"
    path.write_bytes(b"# caf\xe9 model, exported in latin-1\n" + TETRA.encode())
    mesh, albedo = load_mesh(path, up="z")
    assert len(mesh.faces) == 4
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), [8, 8, 8])  # the unit tetrahedron fitted by z


def test_without_charset_normalizer_the_reason_names_the_package(tmp_path, monkeypatch):
    path = tmp_path / "cafe.obj"
    path.write_bytes(b"# caf\xe9\n" + TETRA.encode())
    monkeypatch.setitem(sys.modules, "charset_normalizer", None)  # its import fails
    with pytest.raises(SceneError) as e:
        load_mesh(path, up="z")
    assert str(e.value) == f"{path}: could not be read: trimesh needs the package 'charset-normalizer' for it " \
                           "(pip install charset-normalizer)"


def _draco_tree(required: bool = True) -> dict:
    """A glTF whose one triangle is Draco-compressed, its POSITION accessor with no uncompressed fallback."""
    ext = "KHR_draco_mesh_compression"
    return {"asset": {"version": "2.0"}, "extensionsUsed": [ext], **({"extensionsRequired": [ext]} if required else {}),
            "buffers": [{"byteLength": 4}], "bufferViews": [{"buffer": 0, "byteLength": 4}],
            "accessors": [{"componentType": 5126, "count": 3, "type": "VEC3"},
                          {"componentType": 5123, "count": 3, "type": "SCALAR"}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1,
                                        "extensions": {ext: {"bufferView": 0, "attributes": {"POSITION": 0}}}}]}],
            "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0}


def _draco_glb(required: bool = True) -> bytes:
    """``_draco_tree`` as a GLB (the 4-byte blob is not real Draco data: it is never decoded)."""
    js = json.dumps(_draco_tree(required)).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", 4, 0x004E4942) + bytes(4)
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


@pytest.mark.parametrize("required", [True, False])
def test_a_draco_glb_without_dracopy_names_the_package(tmp_path, monkeypatch, required):
    """Without DracoPy trimesh leaves Draco geometry as zeros: the error says so, not "degenerate", also where the
    file lists the extension as used alone but has no uncompressed fallback."""
    path = tmp_path / "draco.glb"
    path.write_bytes(_draco_glb(required))
    monkeypatch.setitem(sys.modules, "DracoPy", None)  # its import fails
    with pytest.raises(SceneError) as e:
        load_mesh(path)
    assert str(e.value) == f"{path}: could not be read: it uses Draco mesh compression (KHR_draco_mesh_compression)" \
                           ", which trimesh decodes with the package 'DracoPy' (pip install DracoPy)"


def test_a_draco_primitive_with_an_uncompressed_fallback_needs_no_dracopy():
    from gennbv_warp.scenes.readers import needs_draco

    tree = _draco_tree(required=False)
    tree["accessors"][0]["bufferView"] = 0  # the fallback a reader without Draco uses
    assert not needs_draco(tree) and needs_draco(_draco_tree(required=False))
    assert not needs_draco({"meshes": [{"primitives": "not a list"}]})  # malformed: trimesh says why


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off", ".glb"])
def test_random_bytes_give_a_scene_error(tmp_path, suffix):
    for seed in range(3):
        path = tmp_path / f"noise{seed}{suffix}"
        path.write_bytes(np.random.default_rng(seed).bytes(4000))
        with pytest.raises(SceneError) as e:
            load_mesh(path)
        msg = str(e.value)
        assert msg.startswith(f"{path}: ") and "\n" not in msg and "ModuleNotFound" not in msg, msg


# --------------------------------------------------------------------------------------------- property-based
_floats = st.one_of(
    st.floats(-1e3, 1e3, allow_nan=False),
    st.sampled_from([0.0, 1.0, -1.0, 1e-30, 1e30, 1e300, -1e300, float("nan"), float("inf"), -float("inf")]),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
)


@st.composite
def _mesh_arrays(draw):
    """Vertices [n, 3] (any floats, or a degenerate set: all equal, collinear, flat) and faces [m, 3]."""
    n = draw(st.sampled_from([0, 3, 4, 5, 6, 8, 10]))
    kind = draw(st.sampled_from(["any", "scaled", "scaled", "equal", "collinear", "flat"]))
    v = draw(arrays(np.float64, (n, 3), elements=_floats, fill=st.nothing()))
    if kind == "scaled":  # ordinary coordinates in units from 1e-12 to 1e12, far from the origin or not
        unit = 10.0 ** draw(st.integers(-12, 12))
        v = draw(arrays(np.float64, (n, 3), elements=st.floats(-1, 1), fill=st.nothing())) * unit
        v += draw(st.sampled_from([0.0, 1.0, 1e6]))
    elif kind == "equal" and n:
        v[:] = v[0]
    elif kind == "collinear":
        with np.errstate(all="ignore"):  # 0 * inf
            v = np.outer(np.arange(n, dtype=np.float64), draw(arrays(np.float64, 3, elements=_floats)))
    elif kind == "flat":
        v[:, draw(st.integers(0, 2))] = draw(_floats)
    m = draw(st.integers(0, 12)) if n else 0
    beyond = draw(st.sampled_from([0, 0, 0, 3]))  # sometimes indices past the last vertex
    f = draw(arrays(np.int64, (m, 3), elements=st.integers(0, max(n - 1, 0) + beyond), fill=st.nothing()))
    return v, f


def _write(path, v, f):
    """Write the arrays as the suffix's format: OBJ and OFF as text by hand, PLY / STL (binary) by trimesh."""
    v = v.tolist()  # Python floats: repr gives 1.5, nan, inf
    if path.suffix == ".obj":
        path.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in v) +
                        "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    elif path.suffix == ".off":
        path.write_text(f"OFF\n{len(v)} {len(f)} 0\n" + "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in v) +
                        "".join(f"3 {a} {b} {c}\n" for a, b, c in f))
    else:  # trimesh writes in-range faces only
        f = f % max(len(v), 1)
        with np.errstate(all="ignore"):
            trimesh.Trimesh(np.array(v, np.float64).reshape(-1, 3), f, process=False, validate=False).export(str(path))


def _assert_valid(scene, file_vertices):
    """A valid Scene, fitted to ``rel`` of its size: 1e-5 (float32), or the resolution of the file's coordinates
    relative to the mesh's extent (a 1e-6 mesh at x = 1e6 has only ten bits of it)."""
    rel = 1e-5 + 8 * np.finfo(np.float64).eps * np.abs(file_vertices).max() / np.ptp(file_vertices, axis=0).max()
    v, f = scene.vertices, scene.faces
    assert v.dtype == np.float32 and np.isfinite(v).all() and len(f) > 0
    assert f.dtype == np.int32 and f.min() >= 0 and f.max() < len(v)
    assert scene.face_albedo.shape == (len(f),) and np.all((scene.face_albedo >= 0) & (scene.face_albedo <= 1))
    lo, hi = v.min(0), v.max(0)
    ext = hi - lo
    assert abs(lo[2]) <= rel * ext.max() and np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=rel * ext.max())
    assert np.all(ext > 0) and np.isclose(np.max(ext / DEFAULT_FIT), 1.0, rtol=rel)
    p = scene.surface_points
    assert p.shape == (SAMPLES, 3) and np.isfinite(p).all()
    assert np.all(p >= lo - 1e-4 * ext.max()) and np.all(p <= hi + 1e-4 * ext.max())
    origin, dims, keys = fine_lattice(p, scene.fine_voxel_size)
    assert np.array_equal(origin, scene.fine_origin) and np.array_equal(dims, scene.fine_dims)
    assert np.array_equal(keys, scene.fine_voxels)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no numpy overflow or invalid-value warnings either
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(arrays_=_mesh_arrays(), suffix=st.sampled_from([".obj", ".off", ".ply", ".stl"]))
@example(arrays_=(np.array([[0.0, 0.0, 0.0]] * 5 + [[0.0, 1e300, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1e300],
                            [0.0, 0.0, 0.0], [0.0, 0.0, 1e300]]), np.array([[0, 5, 7]])),
         suffix=".off")  # an extent of 2e300: the vertex merge overflowed (found by hypothesis in CI)
def test_any_arrays_load_into_a_valid_scene_or_raise_a_one_line_scene_error(tmp_path, arrays_, suffix):
    v, f = arrays_
    path = tmp_path / f"m{suffix}"
    _write(path, v, f)
    try:
        scenes = load_scenes(path, num_samples=SAMPLES, cache=False, progress=False)
    except SceneError as e:
        msg = str(e)
        assert msg.startswith(f"{path}: ") and "\n" not in msg and len(msg) < 300, msg
        return
    assert len(scenes) == 1
    _assert_valid(scenes[0], v[np.unique(f % len(v))])
