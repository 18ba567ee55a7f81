"""The completion stage's interface: a partial view of an object in, a whole mesh out.

Every backend subclasses :class:`Completer` and registers itself in :data:`COMPLETERS` (a
:class:`~simify_scene.registry.Registry`) with ``@COMPLETERS.register("name")``;
:func:`make_completer` builds one by name. Meshes are in the world
frame of the observation (z up, the table top at z = 0).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import trimesh

from real2sim.frames import Real2SimError, RGBDFrame
from real2sim.observations import ObjectObservation
from simify_scene.registry import Registry


class CompletionError(Real2SimError):
    """An object that a completion backend cannot turn into a mesh (names the object and why)."""

    def __init__(self, what: str, reason: str, field_name: str = "completion"):
        super().__init__(what, field_name, reason)


class BackendUnavailableError(ImportError):
    """An optional backend's package or local weights are missing (the message says which)."""


@dataclass
class Completion:
    """A completed object.

    Attributes:
        mesh: World-frame triangle mesh (metres). Watertight for the shape-completion backends;
            open for ``tsdf``, which keeps the visible surface only.
        fit: What the mesh is: ``"box"``, ``"revolution"``, ``"extrusion"``, ``"mirror"``,
            ``"hull"``, ``"tsdf"``, ``"image_to_3d"``.
        residual: Median distance (m) from the observed points to the mesh's surface.
        notes: Human-readable lines: candidates tried, their scores, fallbacks taken.
        backend: Name of the backend that made it.
        scores: Per-candidate selection scores (lower is better), where the backend compares some.
    """

    mesh: trimesh.Trimesh
    fit: str
    residual: float
    notes: list[str] = field(default_factory=list)
    backend: str = ""
    scores: dict[str, float] = field(default_factory=dict)

    @property
    def watertight(self) -> bool:
        """Whether the mesh is closed (every edge shared by exactly two faces)."""
        return bool(self.mesh.is_watertight)


class Completer(ABC):
    """A completion backend."""

    #: Registry name of the backend, set by ``COMPLETERS.register``.
    name: str = ""

    @abstractmethod
    def complete(self, observation: ObjectObservation, frames: list[RGBDFrame]) -> Completion:
        """Make a mesh of ``observation``'s object.

        Args:
            observation: The object's world points, colours, and one mask per frame.
            frames: The frames the masks belong to, each with its world ``camera_pose``.

        Returns:
            The completion.

        Raises:
            CompletionError: The observation cannot be meshed (too few points, no frames...).
        """


#: Backend name -> class; a backend registers itself with ``@COMPLETERS.register("name")``.
COMPLETERS: Registry[type[Completer]] = Registry("completion backend")


def make_completer(name: str, **config: object) -> Completer:
    """Build the backend registered as ``name`` with keyword ``config``.

    Raises:
        ValueError: No backend of that name (the message lists the valid ones), or a config
            key the backend does not take.
    """
    cls = COMPLETERS.get(name)
    try:
        return cls(**config)
    except TypeError as error:
        raise ValueError(f"completion backend {name!r}: bad config {config}: {error}") from error
