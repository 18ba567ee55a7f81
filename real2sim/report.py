"""The real2sim report: numbered masks, each mesh beside its partial cloud, per-object numbers.

Everything is drawn on the CPU: masks with OpenCV, meshes by ray casting
(:mod:`real2sim.rgbd_renderer`), the layout with matplotlib's Agg backend.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from real2sim.frames import Intrinsics, RGBDFrame, look_at, transform  # noqa: E402
from real2sim.results import ObjectResult, Real2SimResult, object_summary  # noqa: E402
from real2sim.rgbd_renderer import render  # noqa: E402

PANEL = Intrinsics(fx=260.0, fy=260.0, cx=120.0, cy=120.0, width=240, height=240)


def mask_colors(count: int) -> np.ndarray:
    """Distinct RGB colours in [0, 255], one per object."""
    hues = (np.arange(count) * 0.618034) % 1.0
    hsv = np.stack([hues * 179, np.full(count, 200), np.full(count, 255)], -1).astype(np.uint8)
    return cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0].astype(np.float64)


def masks_picture(frame: RGBDFrame, masks: list[np.ndarray], numbers: list[int]) -> np.ndarray:
    """The colour image with each object's mask tinted and its number written on it."""
    out = frame.rgb.astype(np.float64).copy()
    colors = mask_colors(len(masks))
    for mask, color in zip(masks, colors):
        out[mask] = 0.45 * out[mask] + 0.55 * color
    out = np.clip(out, 0, 255).astype(np.uint8)
    scale = max(0.5, frame.intrinsics.width / 640)
    for mask, number in zip(masks, numbers):
        if not mask.any():
            continue
        # Write the number where the mask is thickest, so it lands on the object.
        dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        v, u = np.unravel_index(int(np.argmax(dist)), mask.shape)
        text = str(number)
        (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
        org = (int(u - w / 2), int(v + h / 2))
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 5, cv2.LINE_AA)
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 2)
    return out


def _views(obj: ObjectResult, camera_pose: np.ndarray) -> list[np.ndarray]:
    """The input camera's side of the object and the side it could not see."""
    centre = obj.mesh.bounds.mean(axis=0)
    radius = float(np.linalg.norm(obj.mesh.extents)) / 2
    towards = camera_pose[:3, 3] - centre
    towards[2] = max(towards[2], 0.3 * np.linalg.norm(towards[:2]))
    towards /= np.linalg.norm(towards)
    back = towards * np.array([-1.0, -1.0, 1.0])
    distance = 1.25 * radius * PANEL.fx / PANEL.cx  # the object fills most of the panel
    return [look_at(centre + d * distance, centre) for d in (towards, back)]


def _cloud_image(points: np.ndarray, colors: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points splatted into a PANEL-sized image from ``pose`` (nearest point wins)."""
    image = np.full((PANEL.height, PANEL.width, 3), 255, dtype=np.uint8)
    cam = transform(np.linalg.inv(pose), points)
    ok = cam[:, 2] > 1e-3
    cam, colors = cam[ok], colors[ok]
    u = np.round(PANEL.fx * cam[:, 0] / cam[:, 2] + PANEL.cx).astype(int)
    v = np.round(PANEL.fy * cam[:, 1] / cam[:, 2] + PANEL.cy).astype(int)
    inside = (u >= 1) & (u < PANEL.width - 1) & (v >= 1) & (v < PANEL.height - 1)
    order = np.argsort(-cam[inside, 2])  # far first, near drawn last
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            image[v[inside][order] + dv, u[inside][order] + du] = colors[inside][order]
    return image


def _mesh_image(obj: ObjectResult, pose: np.ndarray, color: np.ndarray) -> np.ndarray:
    shot = render([obj.mesh], PANEL, pose, colors=[color])
    image = shot.frame.rgb.copy()
    image[shot.instance < 0] = 255  # white background, like the cloud's
    return image


def objects_picture(result: Real2SimResult) -> plt.Figure:
    """One row per object: partial cloud, mesh from the camera's side, mesh from behind."""
    objects = result.objects
    pose = result.segmentation.frames[0].camera_pose
    fig, axes = plt.subplots(len(objects), 3, figsize=(7.5, 2.6 * len(objects)), squeeze=False)
    colors = mask_colors(len(objects)) / 255.0
    for row, (obj, color) in enumerate(zip(objects, colors)):
        front, back = _views(obj, pose)
        seg_obj = result.segmentation.objects[row]
        cloud = _cloud_image(obj.points, (seg_obj.colors * 255).astype(np.uint8), front)
        images = [cloud] + [_mesh_image(obj, view, color) for view in (front, back)]
        titles = [
            f"{obj.number}: {obj.name} — partial view ({len(obj.points)} points)",
            f"{obj.completion.fit} mesh, camera side",
            "unseen side",
        ]
        for ax, image, title in zip(axes[row], images, titles):
            ax.imshow(image)
            ax.set_title(title, fontsize=7)
            ax.axis("off")
    fig.tight_layout()
    return fig


def write_masks_preview(path: Path, segmentation) -> None:
    """The numbered masks of the first view, alone (when no scene can be written yet)."""
    frame = segmentation.frames[0]
    numbers = [o.number for o in segmentation.objects]
    picture = masks_picture(frame, [o.masks[0] for o in segmentation.objects], numbers)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))


def write_report(folder: Path, result: Real2SimResult) -> None:
    """``masks.png``, ``objects.png``, ``report.json`` and ``report.md`` in ``folder``."""
    folder.mkdir(parents=True)
    seg = result.segmentation
    numbers = [o.number for o in seg.objects]
    for v, frame in enumerate(seg.frames):
        picture = masks_picture(frame, [o.masks[v] for o in seg.objects], numbers)
        name = "masks.png" if len(seg.frames) == 1 else f"masks_view{v}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    fig = objects_picture(result)
    fig.savefig(folder / "objects.png", dpi=110)
    plt.close(fig)
    rows = [object_summary(o) for o in result.objects]
    data = {
        "objects": rows,
        "skipped": seg.skipped,
        "task": result.task,
        "seconds": result.seconds,
    }
    (folder / "report.json").write_text(json.dumps(data, indent=2) + "\n")
    lines = [
        "| # | name | role | fit | size (cm) | mass (kg) | parts | residual (mm) | ICP fitness |",
        "|---:|---|---|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        size = " × ".join(f"{v * 100:.1f}" for v in r["size_m"])
        fitness = "–" if r["icp_fitness"] is None else f"{r['icp_fitness']:.2f}"
        lines.append(
            f"| {r['number']} | {r['name']} | {r['role']} | {r['fit']} | {size} |"
            f" {r['mass_kg']:.3f} | {r['parts']} | {r['residual_m'] * 1000:.1f} | {fitness} |"
        )
    if seg.skipped:
        lines += ["", "Skipped:", *[f"- {s}" for s in seg.skipped]]
    timing = ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items())
    lines += ["", f"Time: {timing}.", ""]
    (folder / "report.md").write_text("\n".join(lines))
