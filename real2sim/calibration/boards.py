"""Printed calibration boards: their specification, OpenCV's board object, an image to print.

The marker frame, for every board: origin at the centre of the pattern, x towards the right
edge of the image :func:`board_image` draws, y towards its top edge, z out of the printed face.
A board lying face up on the table, its picture upright as seen from the -y side, is therefore
at yaw 0 with z up. (OpenCV's own board frame, origin at the top-left corner, y down and z into
the face, is turned into it when the corners are matched: :attr:`BoardSpec.marker_from_board`.)
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from simify_scene.files import atomic_write_bytes

#: The board specifications :meth:`BoardSpec.parse` reads.
BOARD_FORMATS = (
    "charuco:COLSxROWS:SQUARE:MARKER:DICT",
    "grid:COLSxROWS:MARKER:GAP:DICT",
    "aruco:MARKER:DICT[:ID]",
)


@dataclass(frozen=True)
class BoardSpec:
    """A printed calibration board.

    Attributes:
        kind: ``"charuco"`` (chessboard with markers in its white squares: the corners are
            saddle points, the most accurate), ``"grid"`` (a grid of ArUco markers) or
            ``"aruco"`` (one marker).
        columns, rows: Squares of a ChArUco board, markers of a grid; 1 x 1 for one marker.
        square: Side of a ChArUco square, metres (0 for the other kinds).
        marker: Side of a marker, metres (its black border included).
        dictionary: OpenCV's name of the marker dictionary, such as ``"DICT_5X5_100"``.
        gap: Space between the markers of a grid, metres.
        marker_id: The id of a single marker (its first id for the other kinds: 0).
    """

    kind: str
    columns: int
    rows: int
    square: float
    marker: float
    dictionary: str
    gap: float = 0.0
    marker_id: int = 0

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """Read a specification such as ``charuco:5x7:0.04:0.03:DICT_5X5_100``.

        Raises:
            ValueError: Not one of :data:`BOARD_FORMATS`, or a board that cannot be made.
        """
        parts = text.strip().split(":")
        kind = parts[0].lower()
        try:
            if kind == "charuco" and len(parts) == 5:
                cols, rows = _grid_size(parts[1])
                spec = cls(kind, cols, rows, float(parts[2]), float(parts[3]), parts[4].upper())
            elif kind == "grid" and len(parts) == 5:
                cols, rows = _grid_size(parts[1])
                spec = cls(
                    kind, cols, rows, 0.0, float(parts[2]), parts[4].upper(), float(parts[3])
                )
            elif kind == "aruco" and len(parts) in (3, 4):
                ident = int(parts[3]) if len(parts) == 4 else 0
                spec = cls(kind, 1, 1, 0.0, float(parts[1]), parts[2].upper(), marker_id=ident)
            else:
                raise ValueError(text)
        except ValueError:
            raise ValueError(
                f"board {text!r}: expected {' or '.join(BOARD_FORMATS)} (sizes in metres, such"
                " as charuco:5x7:0.04:0.03:DICT_5X5_100)"
            ) from None
        spec.check()
        return spec

    def check(self) -> None:
        """Raise ValueError naming what makes this board impossible."""
        name = self.text
        if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
            known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
            raise ValueError(f"board {name}: unknown dictionary; known: {', '.join(known)}")
        lengths = (self.marker, self.square) if self.kind == "charuco" else (self.marker,)
        if not all(math.isfinite(v) and v > 0 for v in lengths) or self.gap < 0:
            raise ValueError(f"board {name}: sizes must be positive metres")
        if self.kind == "charuco" and self.marker >= self.square:
            raise ValueError(f"board {name}: the marker must be smaller than the square")
        if self.kind == "charuco" and min(self.columns, self.rows) < 2:
            raise ValueError(f"board {name}: a ChArUco board needs at least 2 x 2 squares")
        if max(lengths) > 2.0:
            raise ValueError(f"board {name}: sizes are in metres (0.04 for 40 mm)")
        available = len(self.aruco_dictionary().bytesList)
        if self.marker_id < 0 or self.marker_id + self.marker_count > available:
            raise ValueError(
                f"board {name}: needs marker ids {self.marker_id}.."
                f"{self.marker_id + self.marker_count - 1}, {self.dictionary} has {available}"
            )

    @property
    def text(self) -> str:
        """The specification, as :meth:`parse` reads it."""
        size = f"{self.columns}x{self.rows}"
        if self.kind == "charuco":
            return f"charuco:{size}:{self.square:g}:{self.marker:g}:{self.dictionary}"
        if self.kind == "grid":
            return f"grid:{size}:{self.marker:g}:{self.gap:g}:{self.dictionary}"
        return f"aruco:{self.marker:g}:{self.dictionary}:{self.marker_id}"

    @property
    def marker_count(self) -> int:
        """Markers on the board."""
        if self.kind == "charuco":
            return self.columns * self.rows // 2
        return self.columns * self.rows

    @property
    def corner_count(self) -> int:
        """Corners a full view of the board gives: inner chessboard corners or marker corners."""
        if self.kind == "charuco":
            return (self.columns - 1) * (self.rows - 1)
        return 4 * self.marker_count

    @property
    def default_min_corners(self) -> int:
        """Fewest corners an image must show: 6 ChArUco corners, 2 grid markers, 1 marker."""
        return {"charuco": 6, "grid": 8, "aruco": 4}[self.kind]

    @property
    def extent(self) -> tuple[float, float]:
        """Width and height of the pattern, metres."""
        if self.kind == "charuco":
            return self.columns * self.square, self.rows * self.square
        pitch = self.marker + self.gap
        return self.columns * pitch - self.gap, self.rows * pitch - self.gap

    @property
    def marker_from_board(self) -> np.ndarray:
        """``(4, 4)`` from OpenCV's board frame (top-left, y down, z in) to the marker frame."""
        width, height = self.extent
        out = np.diag([1.0, -1.0, -1.0, 1.0])
        out[:2, 3] = [-width / 2.0, height / 2.0]
        return out

    def aruco_dictionary(self):
        """OpenCV's marker dictionary (``cv2.aruco.Dictionary``)."""
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def board(self):
        """The OpenCV board object (``cv2.aruco.CharucoBoard`` or ``GridBoard``)."""
        ids = np.arange(self.marker_id, self.marker_id + self.marker_count, dtype=np.int32)
        size = (self.columns, self.rows)
        if self.kind == "charuco":
            return cv2.aruco.CharucoBoard(
                size, self.square, self.marker, self.aruco_dictionary(), ids
            )
        gap = self.gap if self.kind == "grid" else self.marker  # one marker: the gap is unused
        return cv2.aruco.GridBoard(size, self.marker, gap, self.aruco_dictionary(), ids)


def _grid_size(text: str) -> tuple[int, int]:
    cols, rows = (int(v) for v in text.lower().split("x"))
    if cols < 1 or rows < 1:
        raise ValueError(text)
    return cols, rows


@dataclass(frozen=True)
class BoardImage:
    """A board drawn for printing.

    Attributes:
        pixels: ``(H, W)`` uint8 grey image: the pattern on white, a caption below it.
        pixels_per_metre: Scale of the pattern: print at this resolution (the PNG says so).
        origin: Pixel coordinates of the pattern's top-left corner, where ``(0, 0)`` is the
            centre of the image's top-left pixel (OpenCV's convention).
    """

    pixels: np.ndarray
    pixels_per_metre: float
    origin: tuple[float, float]


def board_image(board: BoardSpec, dpi: float = 300.0, margin: float = 0.01) -> BoardImage:
    """Draw ``board`` at ``dpi`` with a white ``margin`` (metres) and a caption below it.

    The scale is rounded so that a square (a marker for the other kinds) is a whole number of
    pixels, which keeps the pattern exact; the caption says what one must measure once printed.
    """
    unit = board.square if board.kind == "charuco" else board.marker
    unit_px = max(8, round(unit * dpi / 0.0254))
    ppm = unit_px / unit
    width, height = (round(v * ppm) for v in board.extent)
    edge = max(4, round(margin * ppm))
    pattern = board.board().generateImage((width + 2 * edge, height + 2 * edge), None, edge, 1)
    # 3.5 mm lines, starting half-way down the bottom margin: a 5 x 7 board of 35 mm squares
    # with its caption fits A4 and US letter paper
    line = 0.0035 * ppm
    top = pattern.shape[0] - edge // 2
    out = np.full((top + int(round(3.6 * line)), pattern.shape[1]), 255, np.uint8)
    out[: pattern.shape[0]] = pattern[: out.shape[0]]
    what = "square" if board.kind == "charuco" else "marker"
    lines = (
        board.text,
        f"print at 100 %: a {what} must measure {1000 * unit:.1f} mm",
        "marker frame: origin at the pattern's centre, x right, y up, z out of the page",
    )
    font, thick = line / 32.0, max(1, int(round(line / 20.0)))
    for i, text in enumerate(lines):
        y = top + int(round((i + 0.8) * line))
        cv2.putText(out, text, (edge, y), cv2.FONT_HERSHEY_SIMPLEX, font, 0, thick, cv2.LINE_AA)
    return BoardImage(out, ppm, (edge - 0.5, edge - 0.5))


def write_board_image(
    board: BoardSpec, path: str | os.PathLike, dpi: float = 300.0, force: bool = False
) -> BoardImage:
    """Write :func:`board_image` as a PNG that records its print resolution.

    Raises:
        FileExistsError: ``path`` exists and ``force`` is False.
    """
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; pass --force to replace it")
    drawn = board_image(board, dpi)
    buffer = io.BytesIO()
    exact_dpi = drawn.pixels_per_metre * 0.0254
    Image.fromarray(drawn.pixels).save(buffer, format="PNG", dpi=(exact_dpi, exact_dpi))
    atomic_write_bytes(path, buffer.getvalue())
    return drawn
