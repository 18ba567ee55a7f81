"""Physical properties for export: mass, friction, restitution and convex collision parts.

* **Mass** comes from a given mass, or from a density times the mesh's volume. The volume of a
  mesh is defined only when it is watertight; for any other mesh (a TSDF's open shell, say) the
  volume of its convex hull is used instead, and the result says so (``volume_source``).
  The exporter should write the resulting ``mass``: a scene file that gives a ``density`` makes
  the simulator multiply it by the summed volume of the convex parts, which overestimates a
  concave object's mass.
* **Friction and restitution** come from a :class:`PhysicsConfig`: defaults for all objects, with
  overrides per object by name or number (the numbers of the mask picture and roles.json).
* **Collision parts** come from CoACD (seeded, so repeatable), capped at ``max_parts``. Parts
  whose hull has no volume are dropped (the simulator would drop them silently); when CoACD
  fails or leaves nothing, the convex hull of the whole mesh is the one part, and the result
  says why.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import coacd
import numpy as np
import trimesh

from real2sim.frames import Real2SimError
from simify_scene.convex import gpu_compatible_parts
from simify_scene.meshes import MIN_EXTENT_M

log = logging.getLogger(__name__)

#: Where config errors point when the config has no file.
CONFIG = "physics config"
#: Friction and restitution limits of the scene format's schema.
MAX_FRICTION = 10.0
VOLUME_MESH = "mesh"
VOLUME_HULL = "convex_hull"


@dataclass(frozen=True)
class ObjectOverride:
    """Per-object physics that replace the config's defaults; None keeps the default.

    Attributes:
        mass: Mass in kg (give this or ``density``, not both).
        density: Density in kg/m^3.
        friction: Friction coefficient, in [0, 10].
        restitution: Restitution, in [0, 1].
    """

    mass: float | None = None
    density: float | None = None
    friction: float | None = None
    restitution: float | None = None


@dataclass(frozen=True)
class PhysicsConfig:
    """Physics defaults for every object, and overrides by object name or number.

    Attributes:
        density: Default density (kg/m^3): about that of a packaged household good (a camera
            box of 0.35 kg and 1.3 l is 280 kg/m^3; a full bottle is nearer 1000).
        friction: Default friction coefficient.
        restitution: Default restitution.
        decomposition: ``"coacd"`` or ``"convex_hull"`` (one part, no decomposition).
        coacd_threshold: CoACD's concavity threshold (smaller: more, tighter parts).
        max_parts: Most convex parts per object.
        seed: CoACD's seed.
        overrides: ``{name or number: ObjectOverride}``; numbers may be given as int or str.
        source: What the config came from (a file), for error messages.
    """

    density: float = 300.0
    friction: float = 0.5
    restitution: float = 0.0
    decomposition: str = "coacd"
    coacd_threshold: float = 0.05
    max_parts: int = 16
    seed: int = 0
    overrides: Mapping[str | int, ObjectOverride] = field(default_factory=dict)
    source: str = CONFIG

    def __post_init__(self) -> None:
        _check_positive(self.source, "density", self.density)
        _check_surface(self.source, "", self.friction, self.restitution)
        if self.decomposition not in ("coacd", "convex_hull"):
            raise Real2SimError(
                self.source,
                "decomposition",
                f"must be 'coacd' or 'convex_hull', got {self.decomposition!r}",
            )
        if not 0 < self.coacd_threshold <= 1:
            raise Real2SimError(
                self.source, "coacd_threshold", f"must be in (0, 1], got {self.coacd_threshold}"
            )
        if int(self.max_parts) != self.max_parts or self.max_parts < 1:
            raise Real2SimError(
                self.source, "max_parts", f"must be a positive integer, got {self.max_parts}"
            )
        for key, override in self.overrides.items():
            where = f"objects.{key}."
            if not isinstance(override, ObjectOverride):
                raise Real2SimError(self.source, where[:-1], "must be an ObjectOverride")
            if override.mass is not None and override.density is not None:
                raise Real2SimError(self.source, where[:-1], "give mass or density, not both")
            if override.mass is not None:
                _check_positive(self.source, where + "mass", override.mass)
            if override.density is not None:
                _check_positive(self.source, where + "density", override.density)
            _check_surface(self.source, where, override.friction, override.restitution)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = CONFIG) -> PhysicsConfig:
        """A config from JSON-like data: the fields above, with overrides under ``"objects"``.

        Example: ``{"density": 400, "objects": {"2": {"mass": 0.3}, "mug": {"friction": 0.8}}}``.

        Raises:
            Real2SimError: Unknown keys, wrong types or values out of range (naming ``source``).
        """
        if not isinstance(data, Mapping):
            raise Real2SimError(source, "-", f"must be an object, got {type(data).__name__}")
        names = {f.name for f in fields(cls)} - {"overrides", "source"}
        unknown = set(data) - names - {"objects"}
        if unknown:
            raise Real2SimError(source, sorted(unknown)[0], f"unknown key; known: {sorted(names)}")
        objects = data.get("objects", {})
        if not isinstance(objects, Mapping):
            raise Real2SimError(source, "objects", "must be an object keyed by name or number")
        known = {f.name for f in fields(ObjectOverride)}
        overrides = {}
        for key, values in objects.items():
            if not isinstance(values, Mapping):
                raise Real2SimError(source, f"objects.{key}", "must be an object")
            bad = set(values) - known
            if bad:
                field_name = f"objects.{key}.{sorted(bad)[0]}"
                raise Real2SimError(source, field_name, f"unknown key; known: {sorted(known)}")
            for name, value in values.items():
                if not _is_number(value):
                    raise Real2SimError(source, f"objects.{key}.{name}", "must be a number")
            overrides[str(key)] = ObjectOverride(**{k: float(v) for k, v in values.items()})
        for name in ("density", "friction", "restitution", "coacd_threshold", "max_parts", "seed"):
            value = data.get(name)
            if value is not None and not _is_number(value):
                raise Real2SimError(source, name, "must be a number")
        if not isinstance(data.get("decomposition", ""), str):
            raise Real2SimError(source, "decomposition", "must be a string")
        return cls(**{k: data[k] for k in names if k in data}, overrides=overrides, source=source)

    def for_object(self, name: str, number: int | None = None) -> ObjectOverride:
        """The object's physics: its overrides by number, then by name (which wins), over defaults.

        Returns:
            An override with friction and restitution always set, and mass or density set.
        """
        merged: dict[str, float | None] = {}
        for key in ([] if number is None else [number, str(number)]) + [name]:
            override = self.overrides.get(key)
            if override is None:
                continue
            values = {f.name: getattr(override, f.name) for f in fields(ObjectOverride)}
            if values["mass"] is not None or values["density"] is not None:
                merged.pop("mass", None)
                merged.pop("density", None)
            merged.update({k: v for k, v in values.items() if v is not None})
        if merged.get("mass") is None and merged.get("density") is None:
            merged["density"] = self.density
        return ObjectOverride(
            mass=merged.get("mass"),
            density=merged.get("density"),
            friction=merged.get("friction", self.friction),
            restitution=merged.get("restitution", self.restitution),
        )


@dataclass(frozen=True, eq=False)
class CollisionParts:
    """Convex collision parts of one object.

    Attributes:
        parts: Convex meshes in the object's frame.
        method: ``"coacd"`` or ``"convex_hull"``.
        note: Why the method differs from the one asked for, or parts were dropped; else None.
    """

    parts: list[trimesh.Trimesh]
    method: str
    note: str | None = None


@dataclass(frozen=True, eq=False)
class PhysicalProperties:
    """Everything the exporter writes about one object's physics.

    Attributes:
        name: The object's name (or ``object_<number>``).
        mass: Mass in kg.
        density: The given density, or the one the given mass implies (kg/m^3).
        volume: The volume used (m^3).
        volume_source: ``"mesh"`` (watertight) or ``"convex_hull"`` (the mesh is not closed).
        friction: Friction coefficient.
        restitution: Restitution.
        collision: The convex collision parts.
        notes: Warnings worth a line in the report (hull volume, decomposition fallback).
    """

    name: str
    mass: float
    density: float
    volume: float
    volume_source: str
    friction: float
    restitution: float
    collision: CollisionParts
    notes: tuple[str, ...] = ()


def check_mesh(mesh: trimesh.Trimesh, name: str) -> None:
    """Reject a mesh that cannot be simulated: empty, non-finite, too thin or without volume.

    Raises:
        Real2SimError: Naming the object, field ``mesh``, and the reason.
    """
    if len(mesh.faces) == 0:
        raise Real2SimError(name, "mesh", "the mesh has no faces")
    if not np.all(np.isfinite(mesh.vertices)):
        raise Real2SimError(name, "mesh", "the mesh has non-finite vertices")
    extents = np.asarray(mesh.extents)
    if extents.min() < MIN_EXTENT_M:
        raise Real2SimError(
            name,
            "mesh",
            f"too small or thin to simulate: extents {np.round(extents, 5).tolist()} m, each"
            f" must be at least {MIN_EXTENT_M} m",
        )
    if not _hull_volume(mesh) > MIN_EXTENT_M**3:
        raise Real2SimError(name, "mesh", "too thin to simulate: its convex hull has no volume")


def mesh_volume(mesh: trimesh.Trimesh, name: str) -> tuple[float, str]:
    """The volume of a closed mesh, or of its convex hull when it is not closed.

    Returns:
        The volume (m^3) and where it came from (``"mesh"`` or ``"convex_hull"``).

    Raises:
        Real2SimError: The mesh cannot be simulated (see :func:`check_mesh`).
    """
    check_mesh(mesh, name)
    if mesh.is_watertight and mesh.is_winding_consistent:
        volume = abs(float(mesh.volume))  # abs: an inside-out closed mesh has negative volume
        if volume > MIN_EXTENT_M**3:
            return volume, VOLUME_MESH
    return _hull_volume(mesh), VOLUME_HULL


def resolve_mass(
    mesh: trimesh.Trimesh,
    name: str,
    *,
    mass: float | None = None,
    density: float | None = None,
) -> tuple[float, float, float, str]:
    """An object's mass from a given mass, or from a density times its volume.

    Args:
        mesh: The object's mesh (metres).
        name: The object's name, for errors.
        mass: The mass (kg); wins when given.
        density: The density (kg/m^3), used when no mass is given.

    Returns:
        ``(mass, density, volume, volume_source)``; the density is the one the mass implies
        when a mass was given.

    Raises:
        Real2SimError: Neither given, a non-positive or non-finite value, or a mesh that cannot
            be simulated; naming the object.
    """
    if mass is None and density is None:
        raise Real2SimError(name, "mass", "give a mass or a density")
    if mass is not None:
        _check_positive(name, "mass", mass)
    else:
        _check_positive(name, "density", density)
    volume, source = mesh_volume(mesh, name)
    if mass is not None:
        return float(mass), float(mass) / volume, volume, source
    return float(density) * volume, float(density), volume, source


def collision_parts(
    mesh: trimesh.Trimesh,
    name: str,
    *,
    threshold: float = 0.05,
    max_parts: int = 16,
    seed: int = 0,
    method: str = "coacd",
) -> CollisionParts:
    """Convex collision parts by CoACD, falling back to the convex hull, each reduced to hulls
    PhysX cooks unchanged on the CPU and the GPU (:func:`simify_scene.convex.gpu_compatible_parts`:
    a long round part may become a few pieces).

    Args:
        mesh: The object's mesh.
        name: The object's name, for errors and notes.
        threshold: CoACD's concavity threshold.
        max_parts: Most parts.
        seed: CoACD's seed.
        method: ``"coacd"``, or ``"convex_hull"`` for one part.

    Returns:
        The parts, the method that made them, and a note on any fallback or dropped part.

    Raises:
        Real2SimError: The mesh cannot be simulated (see :func:`check_mesh`).
    """
    check_mesh(mesh, name)
    found = _decomposed(mesh, name, threshold, max_parts, seed, method)
    pieces = [piece for part in found.parts for piece in gpu_compatible_parts(part)]
    return CollisionParts(pieces, found.method, found.note)


def _decomposed(
    mesh: trimesh.Trimesh, name: str, threshold: float, max_parts: int, seed: int, method: str
) -> CollisionParts:
    """The parts of :func:`collision_parts` before they are made GPU-compatible."""
    if method == "convex_hull":
        return CollisionParts([mesh.convex_hull], "convex_hull")
    try:
        coacd.set_log_level("error")
        result = coacd.run_coacd(
            coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)),
            threshold=threshold,
            max_convex_hull=max_parts,
            seed=seed,
        )
        parts = [trimesh.Trimesh(v, f).convex_hull for v, f in result]
    except Exception as exc:  # CoACD and qhull raise assorted errors on degenerate input
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return _hull_fallback(mesh, name, f"CoACD failed ({reason})")
    # the scene loader refuses a part thinner than MIN_EXTENT_M: a sliver CoACD cut off a scan
    good = [
        p for p in parts if _hull_volume(p) > MIN_EXTENT_M**3 and p.extents.min() >= MIN_EXTENT_M
    ]
    if not good:
        return _hull_fallback(mesh, name, "CoACD returned no part with a volume")
    note = None
    if len(good) < len(parts):
        note = f"{name}: dropped {len(parts) - len(good)} CoACD part(s) without volume"
        log.warning(note)
    return CollisionParts(good, "coacd", note)


def physical_properties(
    mesh: trimesh.Trimesh,
    name: str,
    number: int | None = None,
    config: PhysicsConfig | None = None,
) -> PhysicalProperties:
    """Mass, friction, restitution and collision parts of one object.

    Args:
        mesh: The object's complete mesh, in metres.
        name: The object's name (for overrides, errors and notes).
        number: The object's number (for overrides), if it has one.
        config: The physics config (default: :class:`PhysicsConfig`'s defaults).

    Returns:
        The object's physical properties.

    Raises:
        Real2SimError: The mesh cannot be simulated, naming the object.
    """
    config = config or PhysicsConfig()
    chosen = config.for_object(name, number)
    mass, density, volume, source = resolve_mass(
        mesh, name, mass=chosen.mass, density=chosen.density
    )
    notes = []
    if source == VOLUME_HULL:
        notes.append(f"{name}: the mesh is not watertight; its mass uses the convex hull's volume")
        log.warning(notes[-1])
    collision = collision_parts(
        mesh,
        name,
        threshold=config.coacd_threshold,
        max_parts=config.max_parts,
        seed=config.seed,
        method=config.decomposition,
    )
    if collision.note:
        notes.append(collision.note)
    return PhysicalProperties(
        name=name,
        mass=mass,
        density=density,
        volume=volume,
        volume_source=source,
        friction=float(chosen.friction),
        restitution=float(chosen.restitution),
        collision=collision,
        notes=tuple(notes),
    )


def _hull_fallback(mesh: trimesh.Trimesh, name: str, reason: str) -> CollisionParts:
    note = f"{name}: {reason}; using the convex hull as the one collision part"
    log.warning(note)
    return CollisionParts([mesh.convex_hull], "convex_hull", note)


def _hull_volume(mesh: trimesh.Trimesh) -> float:
    try:
        with np.errstate(invalid="ignore", divide="ignore"):
            return float(mesh.convex_hull.volume)
    except Exception:  # qhull fails on flat or degenerate input: no volume
        return 0.0


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_positive(source: str, field_name: str, value: float) -> None:
    if not (_is_number(value) and np.isfinite(value) and value > 0):
        raise Real2SimError(source, field_name, f"must be a positive number, got {value!r}")


def _check_surface(
    source: str, prefix: str, friction: float | None, restitution: float | None
) -> None:
    if friction is not None and not (np.isfinite(friction) and 0 <= friction <= MAX_FRICTION):
        raise Real2SimError(
            source, prefix + "friction", f"must be in [0, {MAX_FRICTION:g}], got {friction}"
        )
    if restitution is not None and not (np.isfinite(restitution) and 0 <= restitution <= 1):
        raise Real2SimError(source, prefix + "restitution", f"must be in [0, 1], got {restitution}")
