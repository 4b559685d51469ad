"""The ChArUco calibration board: its description, and the OpenCV board built from it.

A ChArUco board is a chessboard whose white squares carry ArUco markers, so each inner corner
has an id and a partly hidden board still gives a pose. ``BoardSpec`` is what the session file
and the config store; ``BoardSpec.cv_board()`` builds the ``cv2.aruco.CharucoBoard``.

Board frame (OpenCV's): origin at the outer corner of the first square, x along the squares of
a row, y along a column, z into the board (away from a camera that sees its printed face).
``hrc-cell calibrate board --output board.png`` prints the board to a file for printing: check
the printed square size with a ruler and put the measured value in the config.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np


class BoardError(ValueError):
    """A bad board description; names the source and the field."""


DICTIONARIES = tuple(
    name for name in dir(cv2.aruco)
    if name.startswith("DICT_") and isinstance(getattr(cv2.aruco, name), int)
)


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 7  # squares along the board's x axis
    squares_y: int = 5
    square_length_m: float = 0.04
    marker_length_m: float = 0.03
    dictionary: str = "DICT_4X4_50"
    legacy_pattern: bool = False  # boards made with OpenCV < 4.6.0 on even-row layouts

    def __post_init__(self) -> None:
        self.validate("<BoardSpec>")

    def validate(self, source: str) -> None:
        def fail(key: str, msg: str) -> BoardError:
            return BoardError(f"{source}: board.{key}: {msg}")

        for key in ("squares_x", "squares_y"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise fail(key, f"expected an integer >= 2, got {v!r}")
        for key in ("square_length_m", "marker_length_m"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise fail(key, f"expected a length in metres > 0, got {v!r}")
        if self.marker_length_m >= self.square_length_m:
            raise fail("marker_length_m",
                       f"must be smaller than square_length_m ({self.square_length_m}), "
                       f"got {self.marker_length_m}")
        if self.dictionary not in DICTIONARIES:
            raise fail("dictionary", f"unknown ArUco dictionary {self.dictionary!r} "
                       "(e.g. DICT_4X4_50, DICT_5X5_100, DICT_6X6_250)")
        n_markers = (self.squares_x * self.squares_y) // 2
        size = int(self.dictionary.rsplit("_", 1)[1])
        if n_markers > size:
            raise fail("dictionary", f"{self.dictionary} has {size} markers, the board needs "
                       f"{n_markers}")
        if not isinstance(self.legacy_pattern, bool):
            raise fail("legacy_pattern", f"expected true or false, got {self.legacy_pattern!r}")

    @property
    def size_m(self) -> tuple[float, float]:
        return (self.squares_x * self.square_length_m, self.squares_y * self.square_length_m)

    @property
    def center_m(self) -> np.ndarray:
        """Centre of the board in the board frame."""
        w, h = self.size_m
        return np.array([w / 2.0, h / 2.0, 0.0])

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_length_m,
                                   self.marker_length_m, d)
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def corner_points(self) -> np.ndarray:
        """(N, 3) board-frame positions of the ChArUco corners, indexed by corner id."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=float).reshape(-1, 3)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Any, source: str) -> BoardSpec:
        if not isinstance(d, dict):
            raise BoardError(f"{source}: board: expected a table/object, got {type(d).__name__}")
        allowed = set(cls.__dataclass_fields__)
        extra = sorted(set(d) - allowed)
        if extra:
            raise BoardError(f"{source}: board.{extra[0]}: unknown key "
                             f"(allowed: {', '.join(sorted(allowed))})")
        try:
            spec = cls.__new__(cls)
            defaults = cls()
            for k in allowed:
                object.__setattr__(spec, k, d.get(k, getattr(defaults, k)))
        except TypeError as e:  # pragma: no cover - dataclass internals
            raise BoardError(f"{source}: board: {e}") from None
        spec.validate(source)
        return spec

    def image(self, px_per_m: float, margin_m: float = 0.0) -> np.ndarray:
        """The board as a grey image at ``px_per_m`` (for printing or rendering), with a
        white margin of ``margin_m`` around the squares."""
        w_m, h_m = self.size_m
        w = int(round(w_m * px_per_m))
        h = int(round(h_m * px_per_m))
        img = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
        m = int(round(margin_m * px_per_m))
        if m > 0:
            img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
        return img
