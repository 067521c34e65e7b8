"""0 A.D.'s artist-made buildings as scene splits: ``zeroad-train``, ``zeroad-val``, ``zeroad-test``.

The meshes are read straight out of the game's ``public.zip`` (Debian's ``0ad-data``:
``/usr/share/games/0ad/mods/public/public.zip``, or ``$GENNBV_ZEROAD_ZIP``), never extracted and never copied into
the repo (they are CC BY-SA). Every ``art/meshes/structural/<name>.pmd`` (``<name>.dae.cached.pmd``) is a candidate.

Selection rule (``select``), in this order; the first rule a mesh fails is its reason:
1. name: one of its ``_``-separated words (digits and a one-letter variant suffix stripped) is a building word
   (``BUILDING_WORDS``: house, temple, tower, barracks, cc, civic, fortress, market, gate, storehouse, ...), and none
   is a drop word (``DROP_WORDS``): props and decorations that 0 A.D. attaches to a building (props, decor, nature,
   trees, shields, banners, tiles, roof, paintings, ...), construction states (found, foundation, scaffolding,
   destroyed, plot, field), ships, siege engines and vehicles, and wall pieces (long, medium, short, curved; wall
   towers and gates stay). Campaign meshes (``campaign*``) are whole settlements and are dropped too.
2. geometry of the part above the game's ground plane (y = 0 in the file; the rest is foundation that 0 A.D. sinks
   into the terrain), in the file's units (about a metre): at least ``min_triangles`` triangles; a footprint (the
   larger horizontal extent) in ``footprint``; a height in ``height``; height / footprint in ``aspect`` (not flat,
   not a pole); and at least ``min_main_cluster`` of the surface area in one spatially connected cluster (surface
   samples on a lattice of 1/32 of the largest extent, 26-connected: the pieces of an artist's mesh rarely share
   vertices, but a building's pieces touch).
3. duplicates: a mesh whose above-ground geometry equals an earlier one's (in name order) is dropped.
``python -m gennbv_warp.scenes.zeroad`` prints what the rule keeps and drops, and why.

Splits: a building's split is fixed by the sha1 of its name (``split_of``): 70 % train, 10 % val, 20 % test, so
they are disjoint and stay stable when the game adds or removes meshes.

Scenes: the above-ground part, z-up (the game is left-handed y-up: (x, y, z) -> (x, z, y)), faces turned to agree
with the file's vertex normals, fitted like any mesh file; constant albedo. ``meta`` reports what was cut or fixed.
They are open, many-piece meshes with floating parts; ground truth samples their outer surface
(``outer_surface``: the insides of walls and rooms without an opening are left out, ``meta["hidden_surface_share"]``
says how much) and none of the faces lying in the ground plane.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import zipfile
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import trimesh

from . import SceneError
from . import cache as _cache
from .houses import fit_transform
from .outer_surface import outer_rejection
from .pmd import PMDError, read_pmd

ZIP_ENV = "GENNBV_ZEROAD_ZIP"
DEFAULT_ZIP = Path("/usr/share/games/0ad/mods/public/public.zip")
MESH_DIR = "art/meshes/structural/"
SPLIT_FRACTIONS = {"train": 0.7, "val": 0.1, "test": 0.2}
ALBEDO = 0.7

BUILDING_WORDS = frozenset("""
    house ho apartment hut temple tower barracks cc civic civ civiccentre center centre governmentcentre fortress
    market gate wonder storehouse farmstead blacksmith forge dock docks superdock range stable workshop arsenal academy
    library gym theater amphitheater palace pagoda shrine stoa gerousia syssiton sissyton ministry embassy camp corral
    kennel tavern mill broch crannog lighthouse pyramid stupa mausoleum propylaea arch capitoline pantheon vesta tophet
    ishtar prytaneion colonnade colony settlement outpost struct
""".split())
DROP_WORDS = {  # kind -> words
    "prop or decoration": """prop props propsa propsb decor decal decals nature tree trees bush grass turf leaves trunk
        trunks plants flowers water waterfall lillies shields banner banners flags sail sails tent shrouds paintings
        reliefs tile tiles tilec roof round dome pediment sphynx statue cauldron lantern barrel box gutter gutters door
        doors fabric cloth stalls rail transp tran dirt marble bixie pivot packed log top hide pedestal feeding mud""",
    "construction state": "found foundation scaffolding destroyed damaged rubble plot field paddy base",
    "ship": "ship boat bireme trireme quinquereme pentekonter barge longship skiff rowboat warship transport",
    "siege engine or vehicle": """siege ram lithobolos oxybeles polybolos scorpio onager mangonel sambuca chariot
        shoushe""",
    "wall piece": "long medium short curved",
}
_DROP_KIND = {w: kind for kind, words in DROP_WORDS.items() for w in words.split()}


@dataclass(frozen=True)
class GeometryRule:
    """Thresholds of the geometry rule, in the file's units (about a metre), on the part above the ground plane."""

    min_triangles: int = 200
    footprint: tuple[float, float] = (6.0, 60.0)
    height: tuple[float, float] = (3.0, 40.0)
    aspect: tuple[float, float] = (0.2, 3.5)
    min_main_cluster: float = 0.5


# ------------------------------------------------------------------------------------------------------- the zip
def zip_path(path: str | os.PathLike | None = None) -> Path:
    """The game's public.zip: ``path``, else ``$GENNBV_ZEROAD_ZIP``, else Debian's location. Raises SceneError
    saying what to install when it is not there."""
    p = Path(path or os.environ.get(ZIP_ENV) or DEFAULT_ZIP).expanduser()
    if not p.is_file():
        raise SceneError(f"{p}: 0 A.D.'s public.zip not found; the zeroad-* splits read it: install Debian's 0ad-data "
                         f"(sudo apt-get install 0ad-data, 1.4 GB) or set ${ZIP_ENV} to a public.zip")
    return p


def mesh_members(zf: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """Building-mesh candidates of the zip: name (path under ``MESH_DIR`` without ``.dae.cached.pmd`` / ``.pmd``)
    -> zip entry, in name order."""
    out = {}
    for info in zf.infolist():
        if info.filename.startswith(MESH_DIR) and info.filename.lower().endswith(".pmd"):
            out[mesh_name(info.filename)] = info
    return dict(sorted(out.items()))


def mesh_name(member: str) -> str:
    """``art/meshes/structural/hele_house_a.dae.cached.pmd`` -> ``hele_house_a``."""
    return re.sub(r"(\.dae\.cached)?\.pmd$", "", member[len(MESH_DIR):], flags=re.IGNORECASE)


def _open(path: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile) as e:
        raise SceneError(f"{path}: could not be read as a zip ({type(e).__name__}: {e})") from e


# -------------------------------------------------------------------------------------------------------- meshes
def name_words(name: str) -> list[str]:
    """Lower-case ``_``-separated words of a mesh name, without digits and a one-letter variant suffix
    (``struct1`` -> ``struct``, ``structB`` -> ``struct``, ``propsa`` stays: it is a drop word itself)."""
    words = []
    for w in re.split(r"[_/\-]+", name.lower()):
        w = w.rstrip("0123456789")
        if len(w) > 3 and w[:-1] in BUILDING_WORDS:
            w = w[:-1]
        if w:
            words.append(w)
    return words


def name_reason(name: str) -> str | None:
    """Why the name rule drops ``name``, or None when it keeps it."""
    if name.lower().startswith("campaign"):
        return "name: campaign settlement"
    words = name_words(name)
    drop = [w for w in words if w in _DROP_KIND]
    if drop:
        return f"name: {_DROP_KIND[drop[0]]} ({drop[0]})"
    if not any(w in BUILDING_WORDS for w in words):
        return "name: no building word"
    return None


def above_ground(data: bytes, name: str) -> tuple[trimesh.Trimesh, dict]:
    """The mesh of one .pmd's bytes above the ground plane (possibly empty), z-up, in file units, faces turned to
    agree with the file's normals; and counts of what was cut, dropped or turned. Raises SceneError for an
    unreadable file."""
    try:
        model = read_pmd(data, name)
    except PMDError as e:
        raise SceneError(str(e)) from e
    v, n = model.z_up()
    faces = model.faces
    tri = v[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ok = np.linalg.norm(cross, axis=1) > 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-30) ** 2
    flip = np.einsum("ij,ij->i", cross, n[faces].sum(1)) < 0
    faces = np.where(flip[:, None], faces[:, ::-1], faces)[ok]
    below = np.all(v[faces][:, :, 2] <= 0.0, axis=1)
    crossing = ~below & np.any(v[faces][:, :, 2] < 0.0, axis=1)
    cut_v, cut_f = trimesh.intersections.slice_faces_plane(v, faces[~below], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0])[:2]
    mesh = trimesh.Trimesh(cut_v, cut_f, process=False)
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    report = {"file_triangles": int(len(model.faces)), "degenerate_faces": int((~ok).sum()),
              "underground_faces": int(below.sum()), "cut_faces": int(crossing.sum()),
              "flipped_faces": int((flip & ok).sum()), "triangles": int(len(mesh.faces))}
    return mesh, report


def main_cluster_fraction(mesh: trimesh.Trimesh, lattice: int = 32, samples: int = 20_000) -> float:
    """Fraction of the surface area in the largest spatially connected cluster: area-weighted samples (seeded) on a
    lattice of ``1/lattice`` of the largest extent, 26-connected (scipy.ndimage.label)."""
    from scipy import ndimage

    pts = trimesh.sample.sample_surface(mesh, samples, seed=0)[0]
    voxel = max(float(np.ptp(pts, axis=0).max()), 1e-9) / lattice
    ijk = np.floor((pts - pts.min(0)) / voxel).astype(np.int64)
    occupied = np.zeros(ijk.max(0) + 1, bool)
    occupied[tuple(ijk.T)] = True
    labels = ndimage.label(occupied, structure=np.ones((3, 3, 3)))[0]
    return float(np.bincount(labels[tuple(ijk.T)])[1:].max() / len(pts))


def geometry_facts(mesh: trimesh.Trimesh) -> dict:
    """What the geometry rule looks at: triangles, size [3] (file units), main cluster fraction, and a digest of
    the geometry (vertex positions rounded to 1 mm, as a set) for finding duplicates."""
    if len(mesh.faces) == 0:
        return {"triangles": 0, "size": [0.0, 0.0, 0.0], "main_cluster": 0.0, "digest": ""}
    size = np.ptp(mesh.vertices, axis=0)
    key = np.unique(np.round(np.asarray(mesh.vertices), 3), axis=0)
    return {"triangles": int(len(mesh.faces)), "size": [round(float(s), 3) for s in size],
            "main_cluster": round(main_cluster_fraction(mesh), 4),
            "digest": hashlib.sha1(key.tobytes() + str(len(mesh.faces)).encode()).hexdigest()}


def geometry_reason(facts: dict, rule: GeometryRule = GeometryRule()) -> str | None:
    """Why the geometry rule drops a mesh with ``facts`` (``geometry_facts``), or None when it keeps it."""
    sx, sy, h = facts["size"]
    foot = max(sx, sy)
    if facts["triangles"] < rule.min_triangles:
        return f"geometry: too few triangles ({facts['triangles']} < {rule.min_triangles})"
    if not rule.footprint[0] <= foot <= rule.footprint[1]:
        return f"geometry: footprint out of range ({foot:.1f} not in {list(rule.footprint)})"
    if not rule.height[0] <= h <= rule.height[1]:
        return f"geometry: height out of range ({h:.1f} not in {list(rule.height)})"
    if not rule.aspect[0] <= h / foot <= rule.aspect[1]:
        return f"geometry: flat or slender (height / footprint {h / foot:.2f} not in {list(rule.aspect)})"
    if facts["main_cluster"] < rule.min_main_cluster:
        return (f"geometry: floating parts (main cluster {facts['main_cluster']:.0%} of the area "
                f"< {rule.min_main_cluster:.0%})")
    return None


# ----------------------------------------------------------------------------------------------------- selection
@dataclass(frozen=True)
class Selection:
    """What the rule keeps (names, in name order) and drops (name -> reason), and the facts it measured."""

    kept: tuple[str, ...]
    dropped: dict[str, str]
    facts: dict[str, dict]

    def reasons(self) -> dict[str, int]:
        """Dropped counts by kind of reason (the reason without its details in brackets)."""
        out: dict[str, int] = {}
        for why in self.dropped.values():
            head = why.split(" (")[0]
            out[head] = out.get(head, 0) + 1
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _code() -> str:
    return _cache.scene_code("pmd", "zeroad", "fitting")


def _zip_stamp(path: Path) -> list:
    st = path.stat()
    return [str(path.resolve()), st.st_size, st.st_mtime_ns]


def select(path: str | os.PathLike | None = None, rule: GeometryRule = GeometryRule()) -> Selection:
    """Apply the selection rule to the zip's meshes. The result is kept in the scene cache folder (keyed by the
    zip's path, size and time, the rule and this code), so only the first call reads the meshes (seconds)."""
    path = zip_path(path)
    key = _cache.source_key("zeroad-selection", _zip_stamp(path), asdict(rule), _code())
    memo = _cache.cache_dir() / f"zeroad-selection-{key}.json"
    try:
        d = json.loads(memo.read_text())
        return Selection(tuple(d["kept"]), d["dropped"], d["facts"])
    except (OSError, ValueError, KeyError):
        pass
    with _open(path) as zf:
        members = mesh_members(zf)
        if not members:
            raise SceneError(f"{path}: no {MESH_DIR}*.pmd in this zip (is it 0 A.D.'s mods/public/public.zip?)")
        kept, dropped, facts, seen = [], {}, {}, {}
        for name, info in members.items():
            why = name_reason(name)
            if why is None:
                try:
                    facts[name] = geometry_facts(above_ground(zf.read(info), f"{path}:{info.filename}")[0])
                    why = geometry_reason(facts[name], rule)
                except SceneError as e:
                    why = f"unreadable ({str(e).split(': ', 2)[-1]})"
            if why is None and facts[name]["digest"] in seen:
                why = f"duplicate (of {seen[facts[name]['digest']]})"
            if why is None:
                seen[facts[name]["digest"]] = name
                kept.append(name)
            else:
                dropped[name] = why
    sel = Selection(tuple(kept), dropped, facts)
    try:
        memo.parent.mkdir(parents=True, exist_ok=True)
        memo.write_text(json.dumps({"kept": sel.kept, "dropped": sel.dropped, "facts": sel.facts}))
    except OSError:
        pass
    return sel


def split_of(name: str) -> str:
    """"train", "val" or "test": the sha1 of ``name`` as a fraction in [0, 1) against ``SPLIT_FRACTIONS``."""
    u = int.from_bytes(hashlib.sha1(name.encode()).digest()[:8], "big") / 2.0 ** 64
    edge = 0.0
    for part, frac in SPLIT_FRACTIONS.items():
        edge += frac
        if u < edge:
            return part
    return part


def split_names(split: str, path: str | os.PathLike | None = None) -> list[str]:
    """Names of the buildings of ``split`` (``zeroad-train``, ``zeroad-val``, ``zeroad-test``), in name order."""
    part = split.removeprefix("zeroad-")
    if part not in SPLIT_FRACTIONS:
        raise KeyError(f"unknown split {split!r} (known: {', '.join('zeroad-' + p for p in SPLIT_FRACTIONS)})")
    return [n for n in select(path).kept if split_of(n) == part]


# --------------------------------------------------------------------------------------------------------- scenes
def build_building(path: str, member: str, fit, outer_surface: bool = True) -> _cache.Built:
    """Mesh, albedo and meta of one building (before ground truth); top level, so that ``functools.partial`` of it
    pickles into a process-pool worker."""
    name = mesh_name(member)
    with _open(Path(path)) as zf:
        mesh, report = above_ground(zf.read(member), f"{path}:{member}")
    if len(mesh.faces) == 0:
        raise SceneError(f"{path}:{member}: nothing above the ground plane (y > 0)")
    raw = np.ptp(mesh.vertices, axis=0)
    s, t = fit_transform(np.asarray(mesh.vertices, np.float64), fit)
    mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * s + t, mesh.faces, process=False)
    meta = {"dataset": "zeroad", "mesh": name, "civ": name.split("_")[0], "zip_member": member, "fit": fit,
            "scale": float(s), "raw_size": [round(float(e), 4) for e in raw],
            "size_m": [round(float(e), 3) for e in np.ptp(mesh.vertices, axis=0)], **report}
    return _cache.Built(mesh, np.full(len(mesh.faces), ALBEDO, np.float32), meta,
                        **outer_rejection(mesh, outer_surface))


def split_sources(split: str, count: int | None, fit, gt: dict, path: str | os.PathLike | None = None) -> list:
    """Load items (source key, build, name, source) of the first ``count`` buildings of ``split`` (all by
    default, at most all), for ``loaders.load_scenes``. The source key hashes the zip entry's CRC-32 and size, so a
    cached scene loads without reading the mesh."""
    zp = zip_path(path)
    names = split_names(split, zp)[: None if count is None else int(count)]
    if not names and count != 0:
        raise SceneError(f"{split}: {zp} holds no building of this split (the selection rule keeps none of its "
                         f"meshes; `python -m gennbv_warp.scenes.zeroad --zip {zp} --list` says why)")
    with _open(zp) as zf:
        infos = mesh_members(zf)
    items, code = [], _code()
    for name in names:
        info = infos[name]
        skey = _cache.source_key("zeroad", info.filename, info.CRC, info.file_size, fit, code, gt)
        items.append((skey, partial(build_building, str(zp), info.filename, fit, gt.get("outer_surface", True)),
                      f"zeroad/{name}",
                      f"{zp}:{info.filename}"))
    return items


def main(argv=None) -> int:
    """Print what the selection rule keeps and drops (counts by reason, split sizes; ``--list`` names them)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m gennbv_warp.scenes.zeroad", description=main.__doc__)
    p.add_argument("--zip", default=None, help=f"0 A.D.'s public.zip (default: ${ZIP_ENV} or {DEFAULT_ZIP})")
    p.add_argument("--list", action="store_true", help="list every mesh with its split or the reason it is dropped")
    args = p.parse_args(argv)
    try:
        sel = select(args.zip)
    except SceneError as e:
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 2
    total = len(sel.kept) + len(sel.dropped)
    print(f"{total} meshes under {MESH_DIR}: {len(sel.kept)} kept, {len(sel.dropped)} dropped")
    for why, n in sel.reasons().items():
        print(f"  {n:4d}  {why}")
    for part in SPLIT_FRACTIONS:
        print(f"zeroad-{part}: {sum(split_of(n) == part for n in sel.kept)} buildings")
    if args.list:
        for name in sorted([*sel.kept, *sel.dropped]):
            print(f"{name}: {'zeroad-' + split_of(name) if name in sel.kept else sel.dropped[name]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
