"""The replay's rerun blueprint: the layout a recording opens on.

One tab per recorded env: a large 3D view of the scene (mesh, camera frustum with its image, trajectory and occupied
voxels; free voxels and the scanned cloud are logged but hidden, one click in the blueprint panel shows them), the
current image and depth beside it, and the coverage curves below. The image is the RGB one when the simulator
renders it (``SimCfg.color = "rgb"``; the grey image is still logged, outside the views), else the grey one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun.blueprint as rrb

TIMELINE = "view"
HIDDEN = ("occupancy/free", "scan")  # logged, hidden by default: free cells wrap the house in a dense wireframe
IMAGES = {"gray": "grey image", "rgb": "RGB image"}  # camera image entity -> its view's name
EYE_OFFSET = np.array([-13.0, -17.0, 11.0])  # metres from the scene centre: the house and the camera ring in view


def env_root(n: int) -> str:
    """Entity path of env ``n``'s scene, camera and voxels."""
    return f"env_{n}"


def curves_root(n: int) -> str:
    """Entity path of env ``n``'s coverage curves."""
    return f"curves/env_{n}"


def scene_view(n: int, centre: Sequence[float], image: str = "gray") -> rrb.Spatial3DView:
    """The 3D view of env ``n``, its orbit eye aimed at ``centre`` (world, metres), the frustum showing ``image``."""
    root = env_root(n)
    centre = np.asarray(centre, np.float64)
    other = [f"- /{root}/camera/{im}" for im in IMAGES if im != image]
    return rrb.Spatial3DView(
        name=f"env {n}: scene", origin="/",
        contents=[f"/{root}/mesh/**", f"/{root}/camera/**", f"- /{root}/camera/depth", *other, f"/{root}/trajectory",
                  f"/{root}/occupancy/**", f"/{root}/scan"],
        overrides={f"/{root}/{path}": rrb.EntityBehavior(visible=False) for path in HIDDEN},
        eye_controls=rrb.EyeControls3D(kind="Orbital", position=centre + EYE_OFFSET, look_target=centre,
                                       eye_up=(0.0, 0.0, 1.0)),
    )


def image_view(n: int, image: str, name: str) -> rrb.Spatial2DView:
    """A 2D view of one image of env ``n``'s camera (``gray``, ``rgb`` or ``depth``), in its pinhole's pixel space."""
    return rrb.Spatial2DView(name=name, origin=f"/{env_root(n)}/camera", contents=[f"$origin/{image}"])


def env_layout(n: int, centre: Sequence[float], image: str = "gray") -> rrb.Container:
    """Env ``n``'s tab: the 3D view (3/4 of the width) beside ``image`` and depth, the coverage curves below."""
    images = rrb.Vertical(image_view(n, image, IMAGES[image]), image_view(n, "depth", "depth (m)"))
    curves = rrb.TimeSeriesView(name="coverage", origin=f"/{curves_root(n)}",
                                axis_y=rrb.ScalarAxis(range=(0.0, 1.0)), plot_legend=rrb.Corner2D.RightBottom)
    top = rrb.Horizontal(scene_view(n, centre, image), images, column_shares=[3, 1])
    return rrb.Vertical(top, curves, row_shares=[3, 1], name=f"env {n}")


def replay_blueprint(env_ids: Sequence[int], centres: Sequence[Sequence[float]], rgb: bool = False) -> rrb.Blueprint:
    """The blueprint of a recording of ``env_ids``, each 3D view aimed at its env's scene centre ``centres[k]``;
    ``rgb``: show the RGB image instead of the grey one."""
    if len(env_ids) != len(centres):
        raise ValueError(f"replay_blueprint: {len(env_ids)} env ids but {len(centres)} scene centres")
    image = "rgb" if rgb else "gray"
    tabs = [env_layout(int(n), c, image) for n, c in zip(env_ids, centres)]
    body = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    return rrb.Blueprint(body, rrb.TimePanel(timeline=TIMELINE, state="expanded"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         auto_layout=False, auto_views=False)
