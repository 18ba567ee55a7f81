"""The :class:`Canvas`: rerun's drawing calls as Simify uses them (meshes, poses, plots, text).

:class:`simify.view.recorder.Recorder` draws Simify's events with it. Entities live under a root
per stage (``scene``, ``search``, ``execution``): ``ROOT/world/...`` is the 3D world (z up,
metres), the rest are plots, tables and pictures. rerun is imported here only, when a Canvas is
made, so that nothing else of the project needs it.
"""

from __future__ import annotations

import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simify.view.errors import ViewerMissing

#: Object colours (RGB), by the object's index in its scene (as robot.execution_pictures).
PALETTE = ((31, 120, 181), (255, 128, 13), (43, 161, 43), (214, 38, 41), (148, 102, 189),
           (140, 87, 74), (227, 120, 194), (23, 191, 207))  # fmt: skip
TABLE_COLOUR = (217, 199, 168)
GENERATION, EXECUTION_TIME = "generation", "execution_s"


def import_rerun():
    """The ``rerun`` module.

    Raises:
        ViewerMissing: rerun-sdk is not installed, or cannot load (named with its reason).
    """
    try:
        import rerun
    except ImportError as exc:
        raise ViewerMissing(str(exc).splitlines()[0] if str(exc) else "") from None
    return rerun


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def quat_xyzw(pose: np.ndarray) -> list[float]:
    """A pose's ``[..., qw, qx, qy, qz]`` quaternion in rerun's order, ``xyzw``."""
    w, x, y, z = (float(v) for v in np.asarray(pose, dtype=np.float64)[3:7])
    return [x, y, z, w]


class Canvas:
    """A rerun recording, and the drawing calls of the viewer.

    Args:
        application_id: The recording's application (the viewer's title).
        file: Write the recording to this ``.rrd`` file.
        relay_port: Host the recording on a local gRPC relay at this port (0: a free one),
            for a web viewer to connect to (:mod:`simify.view.server`).

    Attributes:
        file: The ``.rrd`` file written, None for none.
        stream: The underlying ``rerun.RecordingStream``.
        relay_uri: The relay's address (``rerun+http://127.0.0.1:PORT/relay``), or None.
    """

    def __init__(
        self,
        application_id: str = "simify",
        *,
        file: str | Path | None = None,
        relay_port: int | None = None,
    ):
        self.rr = rr = import_rerun()
        self.stream = rr.RecordingStream(application_id)
        sinks: list[Any] = []
        self.relay_uri: str | None = None
        self.file = None if file is None else Path(file)
        if relay_port is not None:
            port = int(relay_port) or free_port()
            sinks.append(rr.RelayServerSink("127.0.0.1", port))
            self.relay_uri = f"rerun+http://127.0.0.1:{port}/relay"
        if self.file is not None:
            self.file.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self._partial)))  # renamed when complete
        if sinks:
            self.stream.set_sinks(*sinks)

    @property
    def _partial(self) -> Path:
        return self.file.with_name(self.file.name + ".part")

    # -- time -----------------------------------------------------------------------------
    def at_generation(self, generation: int) -> None:
        """Log what follows at a search's generation (from 1)."""
        self.stream.set_time(GENERATION, sequence=int(generation))

    def no_time(self) -> None:
        """Log what follows on no timeline (a new stage starts: its data is on its own)."""
        self.stream.reset_time()

    def at_seconds(self, seconds: float) -> None:
        """Log what follows at ``seconds`` of an execution."""
        self.stream.set_time(EXECUTION_TIME, duration=float(seconds))

    # -- the world ------------------------------------------------------------------------
    def world(self, root: str, table_top: float, table_size: Sequence[float] | None) -> None:
        """``ROOT/world``: z up, and the table (a box, or a 1.2 m slab for a plane)."""
        rr = self.rr
        self.stream.log(f"{root}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        size = list(table_size) if table_size is not None else [1.2, 1.2, 0.02]
        self.stream.log(
            f"{root}/world/table",
            rr.Boxes3D(
                centers=[[0.0, 0.0, table_top - size[2] / 2]],
                half_sizes=[[s / 2 for s in size]],
                colors=[TABLE_COLOUR],
                fill_mode="solid",
            ),
            static=True,
        )

    def mesh(
        self,
        path: str,
        vertices: np.ndarray,
        faces: np.ndarray,
        colour: Sequence[int],
        *,
        alpha: int = 255,
        label: str | None = None,
    ) -> None:
        """A static mesh in its entity's frame (with smooth normals), and an optional label."""
        rr = self.rr
        normals = _vertex_normals(vertices, faces)
        self.stream.log(
            f"{path}/mesh",
            rr.Mesh3D(
                vertex_positions=np.asarray(vertices, dtype=np.float32),
                triangle_indices=np.asarray(faces, dtype=np.uint32),
                vertex_normals=normals,
                albedo_factor=[*colour[:3], alpha],
            ),
            static=True,
        )
        if label is not None:
            top = float(np.max(np.asarray(vertices)[:, 2])) + 0.02
            self.stream.log(
                f"{path}/label",
                rr.Points3D([[0.0, 0.0, top]], labels=[label], radii=0.002, colors=[colour[:3]]),
                static=True,
            )

    def pose(self, path: str, pose: np.ndarray | None = None, *, matrix=None, static=False) -> None:
        """An entity's pose: ``pose`` ``[x, y, z, qw, qx, qy, qz]`` or a ``(4, 4)`` ``matrix``."""
        rr = self.rr
        if matrix is not None:
            m = np.asarray(matrix, dtype=np.float64)
            transform = rr.Transform3D(translation=m[:3, 3], mat3x3=m[:3, :3])
        else:
            p = np.asarray(pose, dtype=np.float64)
            transform = rr.Transform3D(
                translation=p[:3], quaternion=rr.Quaternion(xyzw=quat_xyzw(p))
            )
        self.stream.log(path, transform, static=static)

    def poses_over_time(self, path: str, times: np.ndarray, matrices: np.ndarray) -> None:
        """An entity's pose at each of ``times`` (s of the execution), ``matrices (T, 4, 4)``."""
        from scipy.spatial.transform import Rotation

        rr = self.rr
        matrices = np.asarray(matrices, dtype=np.float64)
        self.stream.send_columns(
            path,
            indexes=[rr.TimeColumn(EXECUTION_TIME, duration=np.asarray(times, dtype=np.float64))],
            columns=rr.Transform3D.columns(
                translation=matrices[:, :3, 3],
                quaternion=Rotation.from_matrix(matrices[:, :3, :3]).as_quat(),
            ),
        )

    def points(self, path: str, points: np.ndarray, colour: Sequence[int]) -> None:
        """Captured points (world frame), static."""
        self.stream.log(
            path, self.rr.Points3D(points, colors=[colour[:3]], radii=0.0015), static=True
        )

    def axes(self, path: str, length: float = 0.05, *, static: bool = True) -> None:
        """Axes of an entity's frame (a camera, the arm's base, a goal)."""
        self.stream.log(path, self.rr.TransformAxes3D(axis_length=length), static=static)

    # -- plots, text, pictures --------------------------------------------------------------
    def series(self, path: str, name: str, colour: Sequence[int] | None = None) -> None:
        """Name (and colour) a plotted series, once."""
        lines = self.rr.SeriesLines(names=name, colors=None if colour is None else [colour[:3]])
        self.stream.log(path, lines, static=True)

    def scalar(self, path: str, value: float | None) -> None:
        """One value of a plotted series at the current time (None and NaN are skipped)."""
        if value is not None and np.isfinite(value):
            self.stream.log(path, self.rr.Scalars(float(value)))

    def values_over_time(self, path: str, times: np.ndarray, values: np.ndarray) -> None:
        """A plotted series at each of ``times`` (s of the execution)."""
        rr = self.rr
        self.stream.send_columns(
            path,
            indexes=[rr.TimeColumn(EXECUTION_TIME, duration=np.asarray(times, dtype=np.float64))],
            columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
        )

    def bars(self, path: str, values: Sequence[float]) -> None:
        """A static bar chart."""
        self.stream.log(path, self.rr.BarChart(np.asarray(values, dtype=np.float64)), static=True)

    def text(self, path: str, markdown: str, *, static: bool = True) -> None:
        """A Markdown document."""
        doc = self.rr.TextDocument(markdown, media_type=self.rr.MediaType.MARKDOWN)
        self.stream.log(path, doc, static=static)

    def event(self, path: str, line: str, *, warning: bool = False) -> None:
        """A line of a log at the current time."""
        level = "WARN" if warning else "INFO"
        self.stream.log(path, self.rr.TextLog(line, level=level))

    def picture(self, path: str, file: Path, *, static: bool = False) -> None:
        """A PNG or JPEG file, as it is (encoded), at the current time or static."""
        self.stream.log(path, self.rr.EncodedImage(path=file), static=static)

    # -- the end --------------------------------------------------------------------------
    def layout(self, blueprint: Any) -> None:
        """The viewer's layout (a ``rerun.blueprint.Blueprint``)."""
        self.stream.send_blueprint(blueprint)

    def close(self) -> None:
        """Write everything out: the file, written as ``FILE.part`` so far, becomes ``FILE``.

        Without a relay the recording ends here (nothing more is logged); with one it goes on
        serving, and the file's footer is written when the process ends.
        """
        self.stream.flush()
        if self.relay_uri is None:
            self.stream.disconnect()  # drops the file sink, which writes the file's footer
        if self.file is not None and self._partial.exists():
            self._partial.replace(self.file)

    def discard(self) -> None:
        """Drop a recording that failed half-way: no file is left behind."""
        if self.file is not None:
            self._partial.unlink(missing_ok=True)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, f[:, k], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals / np.where(length > 0, length, 1.0)).astype(np.float32)
