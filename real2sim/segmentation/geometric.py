"""The default segmentation: the table plane by RANSAC, objects as 3D clusters above it.

Steps: fit the table (:func:`~real2sim.segmentation.base.fit_table`); keep the points a few
millimetres above it (the threshold grows with the measured depth noise) that lie over the
table's outline and not on a depth jump; cluster them with DBSCAN (eps a few pixel footprints,
so it follows the point density); join the clusters that neighbouring pixels of continuous depth
connect along a long border (a surface seen at a grazing angle, a thin rim); give fragments to
the cluster they touch, and drop candidates that are too small, too flat, too thin or too large
(each reported in ``skipped``); split a cluster whose colours are clearly bimodal and spatially
separate (two touching objects merged: :func:`split_by_color`); then clean the masks in each
image (:func:`refine_labels`), filling what a mask encloses unless it has the table's colour
(a bowl's floor).

Every threshold on depth differences is in pixel footprints, and grows with the depth noise
that each frame measures (:func:`depth_noise`): a sensor such as a RealSense at 640 x 480
jitters by more than a footprint from pixel to pixel, so flat faces seen obliquely would
otherwise be cut into pieces.

Limitation: what the depth alone cannot tell stays split. At 320 x 240 with the
:class:`~real2sim.depth_noise.DepthNoise` model a bowl's thin rim is lost where it turns away
from the camera, and its front (outer wall and front rim) becomes an object of its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from real2sim.frames import RGBDFrame
from real2sim.observations import Segmentation
from real2sim.segmentation.base import (
    SEGMENTERS,
    Segmenter,
    TableFit,
    TableSettings,
    centre_on_objects,
    fit_table,
    observations,
    segmentation,
)

#: Reasons for which a candidate is a fragment that may join the cluster it touches.
_FRAGMENT = ("too small", "too thin", "too flat")


@SEGMENTERS.register("geometric")
@dataclass
class GeometricSegmenter(Segmenter):
    """Table plane by RANSAC, objects as DBSCAN clusters above it, refined with the colours.

    Attributes:
        plane_distance: RANSAC inlier distance, metres.
        min_table_fraction: Least share of the valid points on the table plane.
        max_tilt_deg: With camera poses, most the table may tilt from the world's xy plane.
        min_height: Least height above the table of an object point, metres; the threshold used
            is ``max(min_height, height_sigmas * noise)`` with the table's measured noise.
        height_sigmas: That threshold in units of the table noise.
        eps_pixels: DBSCAN eps in pixel footprints (a pixel's size at the objects' depth)...
        eps_sigmas: ... or this many times the depth noise per pixel (:func:`depth_noise`
            over ``sqrt(6)``, footprints), whichever is larger: noisy points scatter further.
        eps: DBSCAN eps in metres (overrides ``eps_pixels``).
        edge_ratio: Leave out of the clustering pixels at a depth jump, whose 3 x 3
            neighbourhood spans more than this many footprints in depth and bends (flying
            pixels, :func:`depth_edges`); None keeps them.
        edge_sigmas: ... or this many times its robust spread in the frame, whichever is larger
            (a noisy sensor: :func:`depth_edges`).
        link_ratio: Join the clusters of neighbouring pixels (8-neighbours, not cut) whose
            depths differ by less than this many footprints: surfaces seen at a grazing angle,
            whose points lie further apart than ``eps``; None joins none.
        link_sigmas: ... or this many times the frame's depth noise, whichever is larger.
        only_over_table: Ignore points that do not lie over the table's convex outline.
        min_points: Least pixels (all views) of an object.
        min_area: Least surface seen of an object (pixel footprints summed over all views), m².
        min_extent: Least largest dimension of an object, metres.
        min_thickness: Least height of an object's top above the table, metres.
        min_width: Least horizontal width (the smaller principal extent), metres.
        max_extent: Largest horizontal length of an object, metres (larger: walls, clutter).
        split_colors: Split clusters whose colours are bimodal and spatially separate.
        min_color_distance: Least distance between the two colour modes (chromaticity x 100).
        grow_pixels: Pixels a mask may grow over low points at its feet.
        fill_enclosed: Give a mask the unlabelled region it encloses in an image, unless that
            has the table's colour (the floor of a bowl, too low to tell from the table by its
            height; :func:`refine_labels`).
    """

    plane_distance: float = 0.01
    min_table_fraction: float = 0.15
    max_tilt_deg: float = 10.0
    min_height: float = 0.004
    height_sigmas: float = 4.0
    eps_pixels: float = 3.0
    eps_sigmas: float = 3.5
    eps: float | None = None
    edge_ratio: float | None = 4.0
    edge_sigmas: float = 6.0
    link_ratio: float | None = 5.0
    link_sigmas: float = 4.0
    only_over_table: bool = True
    min_points: int = 30
    min_area: float = 4e-4
    min_extent: float = 0.015
    min_thickness: float = 0.008
    min_width: float = 0.005
    max_extent: float = 0.6
    split_colors: bool = True
    min_color_distance: float = 10.0
    grow_pixels: int = 3
    fill_enclosed: bool = True

    def segment(self, frames: Sequence[RGBDFrame]) -> Segmentation:
        """See :meth:`Segmenter.segment`."""
        fit = fit_table(
            frames,
            TableSettings(
                self.plane_distance, self.min_table_fraction, max_tilt_deg=self.max_tilt_deg
            ),
        )
        noise = [depth_noise(f) for f in fit.frames]
        above, cut, notes = self._above(fit, noise)
        pts = np.concatenate([p[a] for p, a in zip(fit.points, above)])
        rgb = np.concatenate([f.rgb[a] for f, a in zip(fit.frames, above)]) / 255.0
        area = np.concatenate(
            [
                f.depth[a].astype(np.float64) ** 2 / (f.intrinsics.fx * f.intrinsics.fy)
                for f, a in zip(fit.frames, above)
            ]
        )
        if len(pts) == 0:
            return segmentation(fit, [], notes, self.name)
        spread = max(self.eps_pixels, self.eps_sigmas * max(noise) / np.sqrt(6.0))
        eps = self.eps or spread * self._footprint(fit, above)
        links = image_links(fit.frames, above, noise, self.link_ratio, self.link_sigmas)
        clusters = self._clusters(pts, area, eps, links)
        kept = [c for c in clusters if not c.reason]
        if self.split_colors:
            kept = [
                _Cluster(c.index[part])
                for c in kept
                for part in split_by_color(
                    pts[c.index], rgb[c.index], eps, self.min_color_distance, self.min_points
                )
            ]
        grow = max(1.5e-3, 2.0 * fit.noise)
        labels = [
            refine_labels(
                lab,
                f,
                fit.heights(i),
                grow,
                self.grow_pixels,
                max(self.edge_ratio or 4.0, self.link_sigmas * n / np.sqrt(3.0)),
                table_color=f.rgb[t].mean(axis=0) if self.fill_enclosed and t.any() else None,
            )
            for i, (lab, f, n, t) in enumerate(
                zip(_label_images(fit, above, cut, pts, kept, eps), fit.frames, noise, fit.table)
            )
        ]
        objects, small = observations(fit, labels, min_height=grow, min_points=self.min_points)
        offset = centre_on_objects(fit, objects)
        specks = [c for c in clusters if c.reason and len(c.index) < self.min_points]
        skipped = [
            "candidate near x={:+.3f}, y={:+.3f} m: {}".format(
                *(pts[c.index, :2].mean(axis=0) - offset), c.reason
            )
            for c in clusters
            if c.reason and len(c.index) >= self.min_points
        ]
        if specks:
            skipped.append(
                f"{len(specks)} specks of fewer than min_points={self.min_points} points: ignored"
            )
        return segmentation(fit, objects, skipped + small + notes, self.name)

    def _above(
        self, fit: TableFit, noise: list[float]
    ) -> tuple[list[np.ndarray], list[np.ndarray], list[str]]:
        """Per frame, the pixels to cluster and those cut at depth jumps; notes for the user."""
        threshold = max(self.min_height, self.height_sigmas * fit.noise)
        above = [
            f.valid & (np.nan_to_num(fit.heights(i), nan=-1.0) > threshold)
            for i, f in enumerate(fit.frames)
        ]
        notes = []
        if self.only_over_table:
            outside = 0
            for a, p in zip(above, fit.points):
                over = fit.over_table(p[a][:, :2])
                outside += int((~over).sum())
                a[a] = over
            if outside >= self.min_points:
                notes.append(
                    f"{outside} points above the table plane but outside the table's "
                    "outline: ignored"
                )
        cut = [np.zeros_like(a) for a in above]
        if self.edge_ratio:
            cut = [
                a & depth_edges(f, self.edge_ratio, self.edge_sigmas, n)
                for a, f, n in zip(above, fit.frames, noise)
            ]
            above = [a & ~c for a, c in zip(above, cut)]
        return above, cut, notes

    @staticmethod
    def _footprint(fit: TableFit, above: list[np.ndarray]) -> float:
        """The median size of a pixel at the depth of the above-table points, metres."""
        sizes = [f.depth[a] / f.intrinsics.fx for f, a in zip(fit.frames, above) if a.any()]
        return float(np.median(np.concatenate(sizes)))

    def _clusters(
        self, pts: np.ndarray, area: np.ndarray, eps: float, links: np.ndarray | None = None
    ) -> list[_Cluster]:
        """DBSCAN over voxel centres (voxel eps / 2), joined along the image links; fragments
        join the cluster they touch.

        Args:
            pts: ``(P, 3)`` points.
            area: ``(P,)`` surface each point stands for, m².
            eps: DBSCAN eps, metres.
            links: ``(L, 2)`` pairs of point indices that belong together (neighbours in an
                image with continuous depth, :func:`image_links`): their clusters are joined,
                and a point DBSCAN left out joins the cluster it is linked to.

        Returns:
            All candidates, largest first, as indices into ``pts``; a rejected one carries
            its reason.
        """
        voxel = eps / 2.0
        keys = np.floor(pts / voxel).astype(np.int64)
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        centres = np.zeros((len(counts), 3))
        np.add.at(centres, inverse, pts)
        centres /= counts[:, None]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
        plabels = np.asarray(cloud.cluster_dbscan(eps, 3))[inverse]
        if links is not None and len(links):
            plabels = _join_links(plabels, links, min_group=self.min_points)
        out = [_Cluster(index) for index in _groups(plabels)]
        for c in out:
            c.reason = self._reject(pts[c.index], float(area[c.index].sum()))
        kept = [c for c in out if not c.reason]
        if not kept:
            return out
        owner = np.concatenate([np.full(len(c.index), i) for i, c in enumerate(kept)])
        tree = cKDTree(np.concatenate([pts[c.index] for c in kept]))
        for c in out:
            if c.reason.startswith(_FRAGMENT):
                dist, near = tree.query(pts[c.index], distance_upper_bound=2.0 * eps)
                if np.isfinite(dist).any():
                    target = kept[np.bincount(owner[near[np.isfinite(dist)]]).argmax()]
                    target.index = np.concatenate([target.index, c.index])
                    c.index = np.zeros(0, dtype=np.int64)
        return [c for c in out if len(c.index)]

    def _reject(self, pts: np.ndarray, area: float) -> str:
        """Why a candidate is no object (empty if it is one)."""
        if len(pts) < self.min_points:
            return f"too small: {len(pts)} points (< min_points={self.min_points})"
        if area < self.min_area:
            return f"too small: {1e4 * area:.1f} cm² seen (< min_area={1e4 * self.min_area:g} cm²)"
        lo, hi = np.percentile(pts, [2.0, 98.0], axis=0)
        extent = float(np.max(hi - lo))
        if extent < self.min_extent:
            return f"too small: {1000 * extent:.0f} mm across (< min_extent={self.min_extent:g} m)"
        xy = pts[:, :2] - pts[:, :2].mean(axis=0)
        axes = np.linalg.svd(xy[:: max(1, len(xy) // 5000)], full_matrices=False)[2]
        spans = np.percentile(xy @ axes.T, [2.0, 98.0], axis=0)
        width, length = np.sort(spans[1] - spans[0])
        if length > self.max_extent:
            return f"too large: {length:.2f} m long (> max_extent={self.max_extent:g} m)"
        if hi[2] < self.min_thickness:
            return (
                f"too flat: top {1000 * hi[2]:.0f} mm above the table "
                f"(< min_thickness={self.min_thickness:g} m)"
            )
        if width < self.min_width:
            return f"too thin: {1000 * width:.0f} mm wide (< min_width={self.min_width:g} m)"
        return ""


def image_links(
    frames: Sequence[RGBDFrame],
    above: list[np.ndarray],
    noise: list[float],
    ratio: float | None,
    sigmas: float,
    gap: int = 2,
) -> np.ndarray:
    """Pairs of stacked above-table points that are neighbours in an image, depth continuous.

    Two 8-neighbours are linked when their depths differ by less than ``max(ratio, sigmas *
    noise / sqrt(3))`` footprints (times ``sqrt(2)`` for diagonal neighbours), ``noise`` being
    the frame's :func:`depth_noise` (the spread of a first difference is ``1 / sqrt(3)`` of a
    second difference's). So are two pixels in a row, column or diagonal with at most ``gap``
    pixels of invalid depth between them, and the same limit (not more for the distance): a
    sensor loses pixels along a thin rim or at a grazing angle that are still one surface.

    Returns:
        ``(L, 2)`` point indices into the points stacked frame by frame (``ratio`` None: none).
    """
    out, start = [np.zeros((0, 2), dtype=np.int64)], 0
    for frame, a, n in zip(frames, above, noise):
        index = np.full(a.shape, -1, dtype=np.int64)
        index[a] = np.arange(start, start + a.sum())
        start += int(a.sum())
        if ratio is None:
            continue
        depth = np.where(a, frame.depth, np.nan).astype(np.float64)
        limit = max(ratio, sigmas * n / np.sqrt(3.0)) / frame.intrinsics.fx
        invalid = ~frame.valid
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            for k in range(1, gap + 2):

                def view(image, j, k=k, dy=dy, dx=dx):  # pixels j steps along from the first
                    h, w = image.shape
                    oy, ox = k * dy, k * dx
                    return image[
                        j * dy : h - oy + j * dy, max(0, -ox) + j * dx : w - max(0, ox) + j * dx
                    ]

                p, q = view(index, 0), view(index, k)
                dp, dq = view(depth, 0), view(depth, k)
                with np.errstate(invalid="ignore"):
                    ok = (
                        (p >= 0)
                        & (q >= 0)
                        & (np.abs(dp - dq) < limit * np.hypot(dy, dx) * np.minimum(dp, dq))
                    )
                for j in range(1, k):
                    ok &= view(invalid, j)
                out.append(np.stack([p[ok], q[ok]], axis=1))
    return np.concatenate(out)


def _join_links(
    labels: np.ndarray, links: np.ndarray, share: float = 0.5, least: int = 5, min_group: int = 30
) -> np.ndarray:
    """Labels (-1 = noise) with the clusters joined that many links connect.

    First each group of noise points (connected by links) joins the cluster it has the most
    links to (or, with at least ``min_group`` points, becomes a cluster of its own). Then two
    clusters join when at least ``max(least, share * sqrt(n))`` links connect them, ``n``
    being the smaller one's size (a shared border about half as long as that cluster is wide):
    a surface that DBSCAN broke where it is seen at a grazing angle, or along the thin rim of a
    mug, has a long one; two touching objects that a few pixels of a steep side connect have
    a short one. Joined clusters count their links again, until no more join.

    Returns:
        New labels (not necessarily consecutive), -1 for the points that stay alone.
    """
    labels = labels.copy()
    a, b = labels[links[:, 0]], labels[links[:, 1]]
    alone = labels < 0
    if alone.any():
        both = links[(a < 0) & (b < 0)]
        n = len(labels)
        graph = coo_matrix((np.ones(len(both)), (both[:, 0], both[:, 1])), shape=(n, n))
        _, group = connected_components(graph, directed=False)
        count = int(labels.max()) + 1
        one = (a < 0) != (b < 0)  # a noise point linked to a clustered one
        noisy = np.where(a[one] < 0, links[one, 0], links[one, 1])
        target = np.where(a[one] < 0, b[one], a[one])
        groups, gi = np.unique(group[alone], return_inverse=True)
        votes = coo_matrix(
            (np.ones(len(noisy)), (np.searchsorted(groups, group[noisy]), target)),
            shape=(len(groups), count),
        ).toarray()
        best = (
            np.where(votes.max(axis=1) > 0, votes.argmax(axis=1), -1)
            if count
            else np.full(len(groups), -1)
        )
        size = np.bincount(gi)
        fresh = (best < 0) & (size >= min_group)
        best[fresh] = count + np.arange(int(fresh.sum()))
        labels[alone] = best[gi]
        a, b = labels[links[:, 0]], labels[links[:, 1]]
    while (count := int(labels.max()) + 1) > 0:  # join, count the links again, until stable
        between = (a >= 0) & (b >= 0) & (a != b)
        pairs, n = np.unique(
            np.sort(np.stack([a[between], b[between]], axis=1), axis=1), axis=0, return_counts=True
        )
        sizes = np.bincount(labels[labels >= 0], minlength=count)
        strong = pairs[n >= np.maximum(least, share * np.sqrt(sizes[pairs].min(axis=1)))]
        if len(strong) == 0:
            break
        graph = coo_matrix(
            (np.ones(len(strong)), (strong[:, 0], strong[:, 1])), shape=(count, count)
        )
        _, comp = connected_components(graph, directed=False)
        labels = np.where(labels >= 0, comp[np.maximum(labels, 0)], -1)
        a, b = labels[links[:, 0]], labels[links[:, 1]]
    return labels


def _groups(labels: np.ndarray) -> list[np.ndarray]:
    """Indices of each label >= 0, largest group first (ties: lower label first)."""
    if labels.max(initial=-1) < 0:
        return []
    order = np.argsort(labels, kind="stable")
    order = order[labels[order] >= 0]
    sizes = np.bincount(labels[order])
    parts = np.split(order, np.cumsum(sizes)[:-1])
    rank = np.argsort(-sizes, kind="stable")
    return [parts[k] for k in rank if sizes[k]]


def _label_images(
    fit: TableFit,
    above: list[np.ndarray],
    cut: list[np.ndarray],
    pts: np.ndarray,
    kept: list[_Cluster],
    eps: float,
) -> list[np.ndarray]:
    """Per frame, the clusters' labels 1..K on their pixels.

    A pixel cut at a depth jump takes the label of the nearest clustered point within
    ``2 eps`` (none if there is none).
    """
    flat = np.zeros(len(pts), dtype=np.int64)
    for label, cluster in enumerate(kept, start=1):
        flat[cluster.index] = label
    owners = flat[flat > 0]
    tree = cKDTree(pts[flat > 0]) if len(owners) else None
    labels, start = [], 0
    for a, c, p in zip(above, cut, fit.points):
        lab = np.zeros(a.shape, dtype=np.int64)
        lab[a] = flat[start : start + a.sum()]
        start += a.sum()
        if tree is not None and c.any():
            dist, near = tree.query(p[c], distance_upper_bound=2.0 * eps)
            lab[c] = np.where(np.isfinite(dist), owners[np.minimum(near, len(owners) - 1)], 0)
        labels.append(lab)
    return labels


@dataclass
class _Cluster:
    """A candidate object: indices into the stacked above-table points, and why it was dropped."""

    index: np.ndarray
    reason: str = ""


def depth_noise(frame: RGBDFrame) -> float:
    """Robust standard deviation of the depth's second differences, in pixel footprints.

    The second difference ``d[i - 1] - 2 d[i] + d[i + 1]`` (along rows and along columns) is
    about zero on a plane, however obliquely it is seen, so what is left is sensor noise
    (``sqrt(6)`` times the per-pixel noise, for independent noise), surface curvature and the
    few depth jumps, which the median ignores. A footprint is the size of a pixel at its depth
    (``depth / fx``). Zero for exact depth.
    """
    depth = np.where(frame.valid, frame.depth, np.nan).astype(np.float64)
    with np.errstate(invalid="ignore"):
        second = np.concatenate(
            [np.abs(_second_difference(depth, axis)).ravel() / depth.ravel() for axis in (0, 1)]
        )
    second = second[np.isfinite(second)]
    return 1.4826 * float(np.median(second)) * frame.intrinsics.fx if len(second) else 0.0


def _second_difference(depth: np.ndarray, axis: int) -> np.ndarray:
    """``d[i - 1] - 2 d[i] + d[i + 1]`` along ``axis`` (NaN at the border and next to NaN)."""
    out = np.full(depth.shape, np.nan)
    if axis == 0:
        out[1:-1] = depth[2:] - 2.0 * depth[1:-1] + depth[:-2]
    else:
        out[:, 1:-1] = depth[:, 2:] - 2.0 * depth[:, 1:-1] + depth[:, :-2]
    return out


def depth_edges(
    frame: RGBDFrame, ratio: float, sigmas: float = 6.0, noise: float | None = None
) -> np.ndarray:
    """Pixels at a depth jump: their 3 x 3 neighbourhood spans more than ``ratio`` footprints.

    The threshold is ``max(ratio, sigmas * noise)`` footprints, where ``noise`` is the frame's
    :func:`depth_noise` (measured when not given): a sensor whose depth jitters by more than a
    footprint from pixel to pixel has only the jumps that stand out of that noise cut. A plane
    seen at a grazing angle also spans many footprints, but has no second difference: a pixel
    is cut only where a second difference of half the threshold lies in its 3 x 3
    neighbourhood too (a jump, even one smeared over two pixels, has one on both sides), or
    where it spans twice the threshold (a surface seen almost edge-on, as unreliable).

    Cutting them keeps "flying pixels" between a front object and what is behind it from
    bridging two clusters; :func:`refine_labels` gives them back to the masks.
    """
    noise = depth_noise(frame) if noise is None else noise
    threshold = max(ratio, sigmas * noise) / frame.intrinsics.fx
    valid = frame.valid
    depth = np.where(valid, frame.depth, np.nan).astype(np.float64)
    fill = np.nan_to_num(depth, nan=0.0)
    footprint = np.ones((3, 3), bool)
    high = ndimage.maximum_filter(np.where(valid, fill, -np.inf), footprint=footprint)
    low = ndimage.minimum_filter(np.where(valid, fill, np.inf), footprint=footprint)
    second = np.fmax(np.abs(_second_difference(depth, 0)), np.abs(_second_difference(depth, 1)))
    bend = ndimage.maximum_filter(np.nan_to_num(second, nan=0.0), footprint=footprint)
    span = high - low
    return (
        valid
        & (span > threshold * fill)
        & ((bend > 0.5 * threshold * fill) | (span > 2.0 * threshold * fill))
    )


def split_by_color(
    pts: np.ndarray,
    colors: np.ndarray,
    eps: float,
    min_distance: float = 10.0,
    min_points: int = 50,
    min_share: float = 0.15,
    min_fisher: float = 6.0,
    min_purity: float = 0.9,
    depth: int = 2,
    min_chroma_distance: float = 3.0,
) -> list[np.ndarray]:
    """Split a cluster in two where its colours are bimodal and the modes lie apart in space.

    The colour of a point is its chromaticity (shading-invariant) and a little brightness,
    smoothed over its 3D neighbours. A split is kept when 2-means finds two modes that are far
    apart (``min_distance``) and well separated (Fisher ratio ``min_fisher``), each holding at
    least ``min_share`` of the points, and when the two halves are spatially coherent: on
    average at least ``min_purity`` of a point's neighbours lie in its own half (text on a label
    interleaves; two objects side by side do not). Applied again to each half up to ``depth``.
    The modes must also differ in chromaticity by ``min_chroma_distance``: two faces of one box
    differ in brightness only, by their shading (a sugar box turned 40 degrees: top and side
    22.6 and 11.5 in brightness, 0.3 apart in chromaticity), and are one object.

    Returns:
        Index arrays into ``pts``, one per part (the whole cluster when it is not split).
    """
    if depth <= 0 or len(pts) < 2 * min_points:
        return [np.arange(len(pts))]
    step = max(1, len(pts) // 20000)
    sub = np.arange(0, len(pts), step)
    tree = cKDTree(pts[sub])
    k = min(10, len(sub))
    _, nn = tree.query(pts[sub], k=k, distance_upper_bound=eps)
    feats = _color_features(colors[sub])
    valid = nn < len(sub)
    smooth = np.where(valid[..., None], feats[np.minimum(nn, len(sub) - 1)], 0.0).sum(1)
    smooth /= valid.sum(1, keepdims=True)
    halves = _two_means(smooth)
    if halves is None:
        return [np.arange(len(pts))]
    c0, c1 = smooth[~halves].mean(0), smooth[halves].mean(0)
    gap = float(np.linalg.norm(c1 - c0))
    proj = smooth @ ((c1 - c0) / max(gap, 1e-9))
    fisher = (proj[halves].mean() - proj[~halves].mean()) ** 2 / (
        proj[halves].var() + proj[~halves].var() + 1e-9
    )
    share = min(halves.mean(), 1.0 - halves.mean())
    same = np.where(valid, halves[np.minimum(nn, len(sub) - 1)] == halves[:, None], False)
    purity = float((same.sum(1) / valid.sum(1)).mean())
    if gap < min_distance or fisher < min_fisher or share < min_share or purity < min_purity:
        return [np.arange(len(pts))]
    if float(np.linalg.norm((c1 - c0)[:2])) < min_chroma_distance:  # shading, not two colours
        return [np.arange(len(pts))]
    if not all(_connected(pts[sub][side], eps) for side in (halves, ~halves)):
        return [np.arange(len(pts))]
    # Every point takes the half of its nearest sampled neighbour.
    full = halves[tree.query(pts, k=1)[1]]
    out = []
    for part in (np.flatnonzero(~full), np.flatnonzero(full)):
        for sub_part in split_by_color(
            pts[part],
            colors[part],
            eps,
            min_distance,
            min_points,
            min_share,
            min_fisher,
            min_purity,
            depth - 1,
            min_chroma_distance,
        ):
            out.append(part[sub_part])
    return out


def _connected(pts: np.ndarray, eps: float, share: float = 0.9) -> bool:
    """True when one DBSCAN component holds ``share`` of the points (no scattered pieces)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    labels = np.asarray(cloud.cluster_dbscan(eps, 3))
    return labels.max() >= 0 and np.bincount(labels[labels >= 0]).max() >= share * len(pts)


def _color_features(colors: np.ndarray) -> np.ndarray:
    """Chromaticity r, g (x 100, intensity-invariant) and 0.3 x brightness (0..100)."""
    eps = 10.0 / 255.0
    total = colors.sum(1, keepdims=True) + 3 * eps
    chroma = (colors[:, :2] + eps) / total
    return np.concatenate([100.0 * chroma, 0.3 * 100.0 * colors.mean(1, keepdims=True)], axis=1)


def _two_means(feats: np.ndarray, iterations: int = 25) -> np.ndarray | None:
    """Deterministic 2-means: start at the 10th and 90th percentile of the main axis."""
    centred = feats - feats.mean(0)
    axis = np.linalg.svd(centred[:: max(1, len(feats) // 5000)], full_matrices=False)[2][0]
    proj = centred @ axis
    centres = np.stack([feats[np.argmin(np.abs(proj - np.percentile(proj, q)))] for q in (10, 90)])
    for _ in range(iterations):
        which = np.linalg.norm(feats[:, None] - centres[None], axis=2).argmin(1).astype(bool)
        if which.all() or not which.any():
            return None
        new = np.stack([feats[~which].mean(0), feats[which].mean(0)])
        if np.allclose(new, centres):
            break
        centres = new
    return which


def refine_labels(
    labels: np.ndarray,
    frame: RGBDFrame,
    heights: np.ndarray,
    grow_height: float,
    grow_pixels: int = 3,
    step_ratio: float = 4.0,
    speck_fraction: float = 0.05,
    min_speck: int = 15,
    fill_share: float = 0.6,
    table_color: np.ndarray | None = None,
    enclose_share: float = 0.9,
) -> np.ndarray:
    """Clean one image's object labels.

    Grows each label over the low pixels at its foot, removes specks, gives each region of
    invalid depth whose border is mostly object pixels to the nearest label, pixel by pixel
    (the holes that dark, shiny or transparent surfaces leave in a depth image), and gives an
    unlabelled region that one label encloses to that label when it is no table seen through
    the object (the floor of a bowl, too low to tell from the table by its height).

    Args:
        labels: ``(H, W)`` int labels, 0 = none.
        frame: The frame (depth, validity, focal length).
        heights: ``(H, W)`` heights above the table (NaN invalid).
        grow_height: Unlabelled pixels higher than this may join an adjacent label...
        grow_pixels: ... up to this many pixels away ...
        step_ratio: ... where the depth changes by less than this many pixel footprints from
            the labelled neighbour (a label does not grow onto what lies behind it).
        speck_fraction: Pieces of a label smaller than this share of its largest piece go.
        min_speck: Pieces smaller than this many pixels go.
        fill_share: Least share of object pixels on an invalid region's border to fill it.
        table_color: The table's mean RGB (0..255); None fills no enclosed region.
        enclose_share: Least share of one label on the border of an unlabelled region, which
            does not touch the image's edge, to fill it: when its pixels' median height is
            above ``grow_height``, or their chromaticity is nearer the label's than the
            table's.

    Returns:
        The cleaned labels (a new array).
    """
    labels = labels.copy()
    _grow_labels(labels, frame, heights, grow_height, grow_pixels, step_ratio)
    _drop_specks(labels, speck_fraction, min_speck)
    _fill_depth_holes(labels, frame.valid, fill_share)
    if table_color is not None:
        labels = _fill_enclosed(labels, frame, heights, grow_height, table_color, enclose_share)
    return labels


def _grow_labels(
    labels: np.ndarray,
    frame: RGBDFrame,
    heights: np.ndarray,
    grow_height: float,
    grow_pixels: int,
    step_ratio: float,
) -> None:
    """Grow each label over the low pixels at its foot, where the depth is continuous (in place).

    See :func:`refine_labels` (``grow_height``, ``grow_pixels``, ``step_ratio``).
    """
    valid = frame.valid
    depth = np.where(valid, frame.depth, np.inf).astype(np.float64)
    free = valid & (np.nan_to_num(heights, nan=-1.0) > grow_height)
    step = step_ratio * np.where(valid, depth, 0.0) / frame.intrinsics.fx
    shifts = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
    for _ in range(grow_pixels):
        add = np.zeros_like(labels)
        for dy, dx in shifts:  # a neighbour's label, where the depth is continuous
            lab = _shift(labels, dy, dx, 0)
            with np.errstate(invalid="ignore"):  # inf - inf where both are invalid
                near = np.abs(_shift(depth, dy, dx, np.inf) - depth) < step
            take = free & (labels == 0) & (add == 0) & (lab > 0) & near
            add[take] = lab[take]
        if not add.any():
            break
        labels[add > 0] = add[add > 0]


def _drop_specks(labels: np.ndarray, speck_fraction: float, min_speck: int) -> None:
    """Unlabel the small pieces of each label (in place).

    See :func:`refine_labels` (``speck_fraction``, ``min_speck``).
    """
    for label in np.unique(labels[labels > 0]):
        mask = (labels == label).astype(np.uint8)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        areas = stats[1:, cv2.CC_STAT_AREA]
        small = np.flatnonzero(areas < max(min_speck, speck_fraction * areas.max())) + 1
        labels[np.isin(comp, small)] = 0


def _fill_depth_holes(labels: np.ndarray, valid: np.ndarray, fill_share: float) -> None:
    """Give each invalid-depth region bordered mostly by objects to the nearest labels (in place).

    See :func:`refine_labels` (``fill_share``).
    """
    kernel = np.ones((3, 3), np.uint8)
    holes, count = ndimage.label(~valid, structure=np.ones((3, 3)))
    if count:
        ring = valid & (ndimage.grey_dilation(holes, footprint=kernel.astype(bool)) > 0)
        owner = ndimage.grey_dilation(holes, footprint=kernel.astype(bool))[ring]
        objects = np.bincount(owner, weights=labels[ring] > 0, minlength=count + 1)
        border = np.bincount(owner, minlength=count + 1)
        fill = objects >= fill_share * np.maximum(border, 1)
        fill[0] = False
        target = fill[holes] & (labels == 0)
        if target.any():
            _, (iy, ix) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
            labels[target] = labels[iy[target], ix[target]]


def _fill_enclosed(
    labels: np.ndarray,
    frame: RGBDFrame,
    heights: np.ndarray,
    grow_height: float,
    table_color: np.ndarray,
    share: float,
) -> np.ndarray:
    """Give each unlabelled region that one label encloses to it, unless it looks like table.

    See :func:`refine_labels` (``table_color``, ``enclose_share``).
    """
    valid = frame.valid
    if not valid.any():
        return labels
    # An invalid pixel counts as what its nearest valid pixel is: a band of invalid depth
    # along a bowl's front rim neither encloses nor opens its floor.
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    seen_as = labels[iy, ix]
    regions, count = ndimage.label(seen_as == 0, structure=np.ones((3, 3)))
    if count == 0:
        return labels
    edge = np.unique(np.concatenate([regions[0], regions[-1], regions[:, 0], regions[:, -1]]))
    footprint = np.ones((3, 3), bool)
    grown = ndimage.grey_dilation(regions, footprint=footprint)
    ring = (regions == 0) & (grown > 0)  # labelled pixels next to a region (the larger id)
    owner, lab = grown[ring], seen_as[ring]
    best = np.zeros(count + 1, dtype=np.int64)
    top = np.zeros(count + 1)
    total = np.bincount(owner, minlength=count + 1).astype(np.float64)
    for label in np.unique(lab):
        n = np.bincount(owner[lab == label], minlength=count + 1)
        better = n > top
        best[better], top[better] = label, n[better]
    candidate = top >= share * np.maximum(total, 1)
    candidate[0] = False
    candidate[edge] = False
    seen = valid & candidate[regions]
    if not seen.any():
        return labels  # no depth at all: the invalid-hole rule of refine_labels decides
    chroma = _chromaticity(frame.rgb.reshape(-1, 3)).reshape(frame.rgb.shape[:2] + (2,))
    table = _chromaticity(np.asarray(table_color, dtype=np.float64).reshape(1, 3))[0]
    ids = np.flatnonzero(candidate)
    ids = ids[np.bincount(regions[seen], minlength=count + 1)[ids] > 0]
    colour = np.stack([ndimage.mean(chroma[..., c], regions * seen, ids) for c in (0, 1)], 1)
    height = np.asarray(ndimage.median(np.nan_to_num(heights, nan=-1.0), regions * seen, ids))
    owned = np.where(labels > 0, labels, 0)
    mine = np.stack([ndimage.mean(chroma[..., c], owned, best[ids]) for c in (0, 1)], 1)
    fill = (height > grow_height) | (
        np.linalg.norm(colour - mine, axis=1) < np.linalg.norm(colour - table, axis=1)
    )
    to = np.zeros(count + 1, dtype=labels.dtype)
    to[ids[fill]] = best[ids[fill]]
    target = to[regions] > 0
    labels[target] = to[regions][target]
    return labels


def _chromaticity(rgb: np.ndarray) -> np.ndarray:
    """``(N, 2)`` r and g chromaticity of ``(N, 3)`` RGB (0..255), times 100."""
    rgb = np.asarray(rgb, dtype=np.float64) + 10.0
    return 100.0 * rgb[:, :2] / rgb.sum(axis=1, keepdims=True)


def _shift(image: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """``out[y, x] = image[y - dy, x - dx]``, ``fill`` where that lies outside the image."""
    h, w = image.shape
    out = np.full_like(image, fill)
    out[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = image[
        max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
    ]
    return out
