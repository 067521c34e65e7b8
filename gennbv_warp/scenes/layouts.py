"""Dataset file layouts (Houses3K, OmniObject3D) and the mesh files of a folder, with unique readable names."""

from __future__ import annotations

import os
import re
from pathlib import Path

from .readers import SUPPORTED_FORMATS

_HOUSES3K = re.compile(r"^BAT(\d+)_SET([A-Za-z]+)_HOUSE(\d+)(_WTR)?\.obj$", re.IGNORECASE)
_OMNI_OBJ = re.compile(r"^(.+)_(\d+)$")


def dataset_layout(path: str | os.PathLike) -> dict | None:
    """Recognize a dataset file layout from its path.

    - Houses3K: ``BAT<b>_SET<X>_HOUSE<n>[_WTR].obj`` -> name ``BAT<b>_SET<X>_HOUSE<n>[_WTR]``.
    - OmniObject3D: ``raw_scans/<cat>/<cat>_<NNN>/Scan/Scan.obj`` -> name ``<cat>_<NNN>``.
    Returns ``{"dataset": ..., "name": ..., <fields>}`` or None.
    """
    p = Path(path)
    m = _HOUSES3K.match(p.name)
    if m:
        return {
            "dataset": "houses3k",
            "name": p.stem,
            "batch": int(m.group(1)),
            "set": m.group(2).upper(),
            "house": int(m.group(3)),
            "wtr": m.group(4) is not None,
        }
    parts = p.parts
    if (
        len(parts) >= 5
        and p.name.lower() == "scan.obj"
        and parts[-2].lower() == "scan"
        and parts[-5] == "raw_scans"
        and parts[-3].startswith(parts[-4] + "_")
    ):
        m = _OMNI_OBJ.match(parts[-3])
        if m and m.group(2).isdigit():
            return {"dataset": "omniobject3d", "name": parts[-3], "category": parts[-4], "index": int(m.group(2))}
    return None


def _natural_key(p: Path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.as_posix())]


def find_mesh_files(folder: str | os.PathLike) -> list[Path]:
    """Every file with a supported suffix under ``folder`` (recursive), in natural sort order of the relative path."""
    folder = Path(folder)
    files = [p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in SUPPORTED_FORMATS]
    return sorted(files, key=lambda p: _natural_key(p.relative_to(folder)))


def scene_names(files: list[Path], root: Path | None = None) -> list[str]:
    """Unique, readable names: the dataset name where a layout is recognized, else the path relative to ``root``
    without suffix (the file name where ``root`` is None); clashes get their suffix back, then a counter."""
    names = []
    for f in files:
        lay = dataset_layout(f)
        if lay:
            names.append(lay["name"])
        else:
            names.append((f.relative_to(root) if root else Path(f.name)).with_suffix("").as_posix())
    counts: dict[str, int] = {}
    for n in names:
        counts[n] = counts.get(n, 0) + 1
    out, seen = [], set()
    for f, n in zip(files, names):
        if counts[n] > 1:
            n = f"{n}{f.suffix.lower()}"
        base, k = n, 1
        while n in seen:
            k += 1
            n = f"{base}~{k}"
        seen.add(n)
        out.append(n)
    return out
