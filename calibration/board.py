"""ChArUco calibration boards: their settings, the OpenCV board, printable files.

A board is printed at exact millimetre scale: the PDF page is the board
plus a white margin, so "print at 100 %" gives squares of the stated size.
The settings travel with the board as a JSON file beside it, which the
wizard reads back so detection uses the board that was printed.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import ConfigError

BOARD_FORMAT = "robot-app-charuco-board"
MM_PER_INCH = 25.4


@dataclass(frozen=True)
class BoardSpec:
    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 40.0
    marker_mm: float = 30.0
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ConfigError(f"a ChArUco board needs at least 3x3 squares, not {self.squares_x}x{self.squares_y}")
        if not 0 < self.marker_mm < self.square_mm:
            raise ConfigError(
                f"the marker ({self.marker_mm} mm) must be smaller than the square ({self.square_mm} mm)"
            )
        if not hasattr(cv2.aruco, self.dictionary):
            raise ConfigError(f"unknown ArUco dictionary {self.dictionary!r}; use one such as DICT_5X5_100")
        markers = (self.squares_x * self.squares_y) // 2
        capacity = int(self.dictionary.rsplit("_", 1)[1])
        if markers > capacity:
            raise ConfigError(f"{self.dictionary} holds {capacity} markers; this board needs {markers}")

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_mm / 1000.0, self.squares_y * self.square_mm / 1000.0

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_mm / 1000.0, self.marker_mm / 1000.0, dictionary
        )

    def image(self, px_per_mm: float = 10.0, margin_mm: float = 0.0) -> np.ndarray:
        """The board as a grayscale uint8 image, ``px_per_mm`` exactly."""
        w = round(self.squares_x * self.square_mm * px_per_mm)
        h = round(self.squares_y * self.square_mm * px_per_mm)
        margin = round(margin_mm * px_per_mm)
        board = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
        return cv2.copyMakeBorder(board, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)

    # --- files ---------------------------------------------------------------
    def to_json(self) -> dict:
        return {"format": BOARD_FORMAT, **asdict(self)}

    @classmethod
    def from_json(cls, data: dict) -> "BoardSpec":
        if data.get("format") != BOARD_FORMAT:
            raise ConfigError("not a robot-app board file; write one with `robot-app calibrate board`")
        fields = {k: data[k] for k in ("squares_x", "squares_y", "square_mm", "marker_mm", "dictionary") if k in data}
        try:
            return cls(**fields)
        except TypeError as exc:
            raise ConfigError(f"the board file is incomplete: {exc}") from None

    @classmethod
    def load(cls, path: Path) -> "BoardSpec":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"board file {path} not found; write one with `robot-app calibrate board`") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"board file {path} is not valid JSON ({exc})") from None
        return cls.from_json(data)


def write_board(spec: BoardSpec, out: Path, margin_mm: float = 10.0, dpi: int = 600) -> list[Path]:
    """Write the printable board (``.pdf`` or ``.png``) and its settings (``.json``).

    The PDF page measures exactly the board plus margins; the PNG carries
    its DPI so image viewers print it at scale too.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".pdf", ".png"):
        raise ConfigError(f"write the board as .pdf or .png, not {out.suffix or 'no extension'}")
    px_per_mm = dpi / MM_PER_INCH
    image = spec.image(px_per_mm=px_per_mm, margin_mm=margin_mm)
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".png":
        from PIL import Image

        Image.fromarray(image).save(out, dpi=(dpi, dpi))
    else:
        _write_pdf(image, out, spec, margin_mm)
    settings = out.with_suffix(".json")
    settings.write_text(json.dumps({**spec.to_json(), "margin_mm": margin_mm, "printed_file": out.name}, indent=2))
    return [out, settings]


def _write_pdf(image: np.ndarray, out: Path, spec: BoardSpec, margin_mm: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w_mm = spec.squares_x * spec.square_mm + 2 * margin_mm
    h_mm = spec.squares_y * spec.square_mm + 2 * margin_mm
    fig = plt.figure(figsize=(w_mm / MM_PER_INCH, h_mm / MM_PER_INCH))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest", extent=(0, w_mm, 0, h_mm))
    ax.set_axis_off()
    fig.savefig(out, format="pdf", metadata={"Title": f"ChArUco {spec.squares_x}x{spec.squares_y}, "
                                             f"{spec.square_mm} mm squares, {spec.marker_mm} mm markers, "
                                             f"{spec.dictionary}; print at 100 %"})
    plt.close(fig)
