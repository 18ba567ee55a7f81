"""CPU-only pictures of arrangements: matplotlib (Agg), no GPU and no Vulkan needed.

:func:`render_arrangement` draws the table top, the static objects at their initial poses and
the dynamic bodies at given poses (e.g. ``info["final_poses"][n]`` of a step) as flat-shaded
meshes, with equal axis scales, and saves a PNG atomically.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from simify_scene.files import atomic_write
from simify_scene.geometry import transform_points
from simify_scene.scene_format import ObjectSpec, SceneSpec

MAX_FACES = 2000  # faces drawn per object
_PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
    "#7f7f7f",
)
_TABLE_COLOUR = "#d8c8a8"
_AMBIENT = 0.35


def render_arrangement(
    scene_spec: SceneSpec,
    dynamic_poses: Any,
    path: str | os.PathLike,
    title: str = "",
    view: tuple[float, float] = (20.0, -60.0),
    size: tuple[float, float] = (6.0, 5.0),
    legend: bool = True,
    dpi: int = 100,
    hidden: Any = None,
) -> Path:
    """Draw one arrangement of a scene and save it as a PNG.

    Args:
        scene_spec: The scene.
        dynamic_poses: ``(B, 7)`` poses ``[x, y, z, qw, qx, qy, qz]`` of ``scene_spec.dynamic``
            (movable objects first, then targets), e.g. ``info["final_poses"][0]``; numpy or
            torch.
        path: The PNG to write (parent folders are created).
        title: Figure title.
        view: Camera ``(elevation, azimuth)`` in degrees.
        size: Figure size in inches.
        legend: Draw a small legend with the object names.
        hidden: Optional ``(B,)`` booleans: dynamic bodies not to draw (e.g. ones that fell
            off the table, whose poses lie far below it).
        dpi: Pixels per inch.

    Returns:
        The path written.

    Raises:
        ValueError: ``dynamic_poses`` has the wrong shape or non-finite entries.

    """
    placed = _placed_objects(scene_spec, dynamic_poses, hidden)
    colours = {
        o.name: to_rgb(_PALETTE[i % len(_PALETTE)]) for i, o in enumerate(scene_spec.objects)
    }
    elev, azim = view
    towards_viewer = _towards_viewer(elev, azim)
    light = _light_direction(elev, azim)
    world = [(obj, transform_points(pose, _draw_mesh(obj).vertices)) for obj, pose in placed]
    lo, hi, table = _bounds_and_table(scene_spec, world)

    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    # The table is under every object: draw it first and sort only the objects' faces.
    ax.computed_zorder = False
    if table is not None:
        normals = np.cross(table[:, 1] - table[:, 0], table[:, 2] - table[:, 0])
        table = table[normals @ towards_viewer > 0.0]  # the slab's far sides are hidden
        ax.add_collection3d(_shaded(table, to_rgb(_TABLE_COLOUR), light, zorder=0))
    ax.add_collection3d(_object_faces(world, colours, towards_viewer, light))
    _set_axes(ax, lo, hi, view)
    if title:
        fig.suptitle(title, fontsize=10, y=0.99)
    if legend:
        handles = [
            Patch(facecolor=colours[o.name], label=f"{o.name} ({o.role})") for o, _ in placed
        ]
        fig.legend(
            handles=handles,
            loc="upper left",
            bbox_to_anchor=(0.0, 0.94),
            fontsize=7,
            frameon=False,
        )
    fig.subplots_adjust(left=0.0, right=0.94, bottom=0.02, top=0.93)
    return _save_png(fig, Path(path))


def _placed_objects(
    scene_spec: SceneSpec, dynamic_poses: Any, hidden: Any
) -> list[tuple[ObjectSpec, np.ndarray]]:
    """The static objects at their initial poses, then the dynamic ones drawn at theirs."""
    poses = _as_numpy(dynamic_poses).astype(np.float64)
    dynamic = scene_spec.dynamic
    if poses.shape != (len(dynamic), 7):
        raise ValueError(
            f"dynamic_poses has shape {poses.shape}, expected ({len(dynamic)}, 7) "
            f"for {[o.name for o in dynamic]}"
        )
    if not np.all(np.isfinite(poses)):
        raise ValueError("dynamic_poses contains NaN or inf")
    placed: list[tuple[ObjectSpec, np.ndarray]] = [
        (o, o.initial_pose.as_array()) for o in scene_spec.by_role("static")
    ]
    keep = np.ones(len(dynamic), dtype=bool) if hidden is None else ~_as_numpy(hidden).astype(bool)
    placed += [(o, p) for o, p, k in zip(dynamic, poses, keep) if k]
    return placed


def _bounds_and_table(
    scene_spec: SceneSpec, world: list[tuple[ObjectSpec, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Bounds of what is drawn (the objects plus a margin, resting on the table top) and the
    table's polygons within them.
    """
    points = np.concatenate([v for _, v in world])
    lo, hi = points.min(axis=0), points.max(axis=0)
    top = scene_spec.table.top_z
    margin = 0.15 * float(np.max(hi[:2] - lo[:2])) + 0.05
    lo[:2] -= margin
    hi[:2] += margin
    lo[2] = min(lo[2], top)
    hi[2] = max(hi[2], top + 0.05)
    table = _table_polygons(scene_spec, lo, hi)
    if table is not None:
        thickness = min(0.05, (scene_spec.table.size or (0, 0, 0.05))[2])
        lo[2] = min(lo[2], top - thickness)
    return lo, hi, table


def _object_faces(
    world: list[tuple[ObjectSpec, np.ndarray]],
    colours: dict[str, tuple[float, float, float]],
    towards_viewer: np.ndarray,
    light: np.ndarray,
) -> Poly3DCollection:
    """Every object's faces in one shaded collection (so matplotlib sorts them together)."""
    faces, colours_per_face = [], []
    for obj, vertices in world:
        mesh = _draw_mesh(obj)
        tris = vertices[mesh.faces]
        if mesh.is_volume:  # closed and consistently wound: drop the faces turned away
            normals = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
            tris = tris[normals @ towards_viewer > 0.0]
        faces.append(tris)
        colours_per_face.append(np.broadcast_to(colours[obj.name], (len(tris), 3)))
    return _shaded(np.concatenate(faces), np.concatenate(colours_per_face), light, zorder=1)


def _set_axes(ax, lo: np.ndarray, hi: np.ndarray, view: tuple[float, float]) -> None:
    """Equal scales on all three axes, an orthographic view, small labels."""
    elev, azim = view
    span = np.maximum(hi - lo, 1e-3)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(span), zoom=0.9)  # equal scale on all three axes
    ax.view_init(elev=elev, azim=azim)
    ax.set_proj_type("ortho")  # so that the faces culled above are exactly the hidden ones
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.set_zlabel("z (m)", fontsize=8)
    ax.tick_params(labelsize=7)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.pane.set_alpha(0.15)


def _as_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor, possibly on a GPU
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _towards_viewer(elev: float, azim: float) -> np.ndarray:
    """Unit vector from the scene towards the (orthographic) camera."""
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _light_direction(elev: float, azim: float) -> np.ndarray:
    """A light from above and over the viewer's left shoulder, in world coordinates."""
    a = np.radians(azim)
    left = np.array([-np.sin(a), np.cos(a), 0.0])
    light = _towards_viewer(elev, azim) + 0.9 * np.array([0.0, 0.0, 1.0]) - 0.4 * left
    return light / np.linalg.norm(light)


_MESH_CACHE: dict[tuple[int, str], trimesh.Trimesh] = {}


def _draw_mesh(obj: ObjectSpec) -> trimesh.Trimesh:
    """The object's visual mesh, simplified to at most ``MAX_FACES`` faces and with long edges
    split so that the painter's sort of matplotlib orders neighbouring faces correctly.
    """
    key = (id(obj.visual), obj.name)
    if key in _MESH_CACHE:
        return _MESH_CACHE[key]
    mesh = obj.visual
    if len(mesh.faces) > MAX_FACES:
        hull = mesh.convex_hull
        if len(hull.faces) <= MAX_FACES:
            mesh = hull
        else:  # keep the largest faces
            keep = np.sort(np.argsort(hull.area_faces)[-MAX_FACES:])
            mesh = trimesh.Trimesh(hull.vertices, hull.faces[keep], process=False)
    extent = float(np.max(mesh.extents))
    for fraction in (0.15, 0.3, 0.6):
        vertices, faces = trimesh.remesh.subdivide_to_size(
            mesh.vertices, mesh.faces, max_edge=fraction * extent, max_iter=6
        )
        if len(faces) <= MAX_FACES:
            mesh = trimesh.Trimesh(vertices, faces, process=False)
            break
    _MESH_CACHE[key] = mesh
    return mesh


def _table_polygons(scene_spec: SceneSpec, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """The table top as a grid of quads (with the slab's sides for a box), clipped to the view.

    A box table is drawn where it overlaps the view's footprint; a plane as the whole
    footprint (a square around the objects).
    """
    table = scene_spec.table
    x0, x1, y0, y1 = lo[0], hi[0], lo[1], hi[1]
    if table.type == "plane":
        side = max(x1 - x0, y1 - y0)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        x0, x1, y0, y1 = cx - side / 2, cx + side / 2, cy - side / 2, cy + side / 2
        lo[:2] = (x0, y0)
        hi[:2] = (x1, y1)
        thickness = 0.0
    else:
        sx, sy, sz = table.size
        x0, x1 = max(x0, -sx / 2), min(x1, sx / 2)
        y0, y1 = max(y0, -sy / 2), min(y1, sy / 2)
        thickness = min(sz, 0.05)
        if x0 >= x1 or y0 >= y1:
            return None
    z = table.top_z
    xs, ys = np.linspace(x0, x1, 9), np.linspace(y0, y1, 9)
    quads = [
        [[xs[i], ys[j], z], [xs[i + 1], ys[j], z], [xs[i + 1], ys[j + 1], z], [xs[i], ys[j + 1], z]]
        for i in range(8)
        for j in range(8)
    ]
    if thickness > 0:
        b = z - thickness
        quads += [
            [[x0, y0, b], [x1, y0, b], [x1, y0, z], [x0, y0, z]],
            [[x1, y0, b], [x1, y1, b], [x1, y1, z], [x1, y0, z]],
            [[x1, y1, b], [x0, y1, b], [x0, y1, z], [x1, y1, z]],
            [[x0, y1, b], [x0, y0, b], [x0, y0, z], [x0, y1, z]],
        ]
    return np.asarray(quads, dtype=np.float64)


def _shaded(polygons: np.ndarray, colours: Any, light: np.ndarray, zorder: int) -> Poly3DCollection:
    """Flat-shaded polygons: each face's colour scaled by its normal against the light."""
    normals = np.cross(polygons[:, 1] - polygons[:, 0], polygons[:, 2] - polygons[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)
    lambert = np.clip(normals @ light, 0.0, 1.0)
    intensity = _AMBIENT + (1.0 - _AMBIENT) * lambert
    rgb = np.clip(np.broadcast_to(colours, (len(polygons), 3)) * intensity[:, None], 0.0, 1.0)
    collection = Poly3DCollection(
        list(polygons), facecolors=rgb, edgecolors=rgb, linewidths=0.2, zorder=zorder
    )
    collection.set_zsort("average")
    return collection


def _save_png(fig: Figure, path: Path) -> Path:
    """Save a figure as a PNG atomically: a temporary file beside ``path``, then a rename."""
    return atomic_write(path, lambda f: fig.savefig(f, format="png"), binary=True)
