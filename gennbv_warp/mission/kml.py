"""KML of a mission (ElementTree): the flight path as one absolute-altitude LineString and a placemark per view with
a KML ``Camera`` (its heading and tilt), for a look in any globe viewer."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

KML_NS = "http://www.opengis.net/kml/2.2"


def _sub(parent: ET.Element, tag: str, text: str | None = None) -> ET.Element:
    e = ET.SubElement(parent, tag)
    if text is not None:
        e.text = text
    return e


def _coords(lat_lon_h: np.ndarray) -> str:
    return " ".join(f"{lon:.8f},{lat:.8f},{h:.3f}" for lat, lon, h in np.atleast_2d(lat_lon_h))


def mission_kml(name: str, path_geo: np.ndarray, views_geo: np.ndarray, headings: np.ndarray,
                pitches: np.ndarray, coverage: np.ndarray) -> ET.ElementTree:
    """``path_geo`` [K, 3] and ``views_geo`` [V, 3]: lat, lon degrees, height metres (absolute); headings and
    pitches in degrees; coverage [V] fractions after each view."""
    ET.register_namespace("", KML_NS)
    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = _sub(root, "Document")
    _sub(doc, "name", name)
    style = _sub(doc, "Style")
    style.set("id", "path")
    line = _sub(style, "LineStyle")
    _sub(line, "color", "ff00a5ff")
    _sub(line, "width", "3")
    pm = _sub(doc, "Placemark")
    _sub(pm, "name", "flight path")
    _sub(pm, "styleUrl", "#path")
    ls = _sub(pm, "LineString")
    _sub(ls, "altitudeMode", "absolute")
    _sub(ls, "coordinates", _coords(path_geo))
    folder = _sub(doc, "Folder")
    _sub(folder, "name", "views")
    for i, (g, yaw, pitch, cov) in enumerate(zip(views_geo, headings, pitches, coverage)):
        pm = _sub(folder, "Placemark")
        _sub(pm, "name", f"view {i}")
        _sub(pm, "description", f"heading {yaw:.1f} deg, pitch {pitch:.1f} deg, coverage {100 * cov:.1f} %")
        cam = _sub(pm, "Camera")
        for tag, val in (("longitude", g[1]), ("latitude", g[0]), ("altitude", g[2]), ("heading", yaw),
                         ("tilt", 90.0 + pitch), ("roll", 0.0)):
            _sub(cam, tag, f"{float(val):.8f}")
        _sub(cam, "altitudeMode", "absolute")
        pt = _sub(pm, "Point")
        _sub(pt, "altitudeMode", "absolute")
        _sub(pt, "coordinates", _coords(g))
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return tree


def write_kml(tree: ET.ElementTree, path: str | Path) -> Path:
    path = Path(path)
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path
