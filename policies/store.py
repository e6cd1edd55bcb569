"""The training-data store: Zarr, chunked, compressed, appendable, resumable.

Layout (one group):
  scenes/rgb       (S, H, W, 3) uint8   the image each scene's pulls start from
  scenes/mask      (S, H, W)    bool    garment mask (the simulator's own)
  scenes/seed      (S,)         int64   scene seed (garment size + crumple)
  scenes/category  (S,)         int8    index into mock_hardware.garments.CATEGORIES
  scenes/difficulty(S,)         int8    index into DIFFICULTY_CODES
  scenes/coverage  (S,)         float32 coverage before any pull
  scenes/iou       (S,)         float32 IoU with the category's target mask
  samples/scene    (N,)         int64   row in scenes/*
  samples/action   (N, 4)       float32 x_px, y_px, theta_rad, distance_px (policy image)
  samples/coverage_delta (N,)   float32 label for smoothing
  samples/iou_delta      (N,)   float32 label for alignment
  samples/slid_m   (N,)         float32 distance the tip actually slid
  samples/contact  (N,)         bool
Rows are committed scene by scene: ``attrs['committed']`` holds the scene
and sample counts of the last complete scene; opening the store for
appending truncates anything beyond (a generation killed mid-scene).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr

from drivers.errors import ConfigError
from mock_hardware.physics import UNRECORDED_CELL_VERSION

FORMAT_VERSION = 1
DIFFICULTY_CODES = ("hard", "easy", "flat")

_SCENE_FIELDS = {
    "seed": ((), "int64"),
    "category": ((), "int8"),
    "difficulty": ((), "int8"),
    "coverage": ((), "float32"),
    "iou": ((), "float32"),
}
_SAMPLE_FIELDS = {
    "scene": ((), "int64"),
    "action": ((4,), "float32"),
    "coverage_delta": ((), "float32"),
    "iou_delta": ((), "float32"),
    "slid_m": ((), "float32"),
    "contact": ((), "bool"),
}


@dataclass
class SceneRecord:
    rgb: np.ndarray
    mask: np.ndarray
    seed: int
    category: int
    difficulty: int
    coverage: float
    iou: float
    samples: dict[str, np.ndarray] = field(default_factory=dict)  # keys of _SAMPLE_FIELDS but "scene"


class DataStore:
    def __init__(self, path: Path, group: zarr.Group) -> None:
        self.path = Path(path)
        self.group = group

    # --- opening -------------------------------------------------------------
    @classmethod
    def create_or_open(cls, path: Path, height: int, width: int, attrs: dict) -> "DataStore":
        path = Path(path)
        if (path / "zarr.json").exists():
            store = cls.open(path, mode="a")
            if store.image_shape != (height, width):
                raise ConfigError(
                    f"{path} holds {store.image_shape[1]}x{store.image_shape[0]} images, not {width}x{height}; "
                    "use another --out or the same resolution"
                )
            store._truncate_to_committed()
            return store
        group = zarr.open_group(str(path), mode="w")
        chunk = 64
        group.create_array("scenes/rgb", shape=(0, height, width, 3), chunks=(chunk, height, width, 3), dtype="uint8")
        group.create_array("scenes/mask", shape=(0, height, width), chunks=(chunk, height, width), dtype="bool")
        for name, (tail, dtype) in _SCENE_FIELDS.items():
            group.create_array(f"scenes/{name}", shape=(0, *tail), chunks=(4096, *tail), dtype=dtype)
        for name, (tail, dtype) in _SAMPLE_FIELDS.items():
            group.create_array(f"samples/{name}", shape=(0, *tail), chunks=(4096, *tail), dtype=dtype)
        group.attrs.update({**attrs, "format_version": FORMAT_VERSION, "committed": {"scenes": 0, "samples": 0}})
        return cls(path, group)

    @classmethod
    def open(cls, path: Path, mode: str = "r") -> "DataStore":
        path = Path(path)
        if not (path / "zarr.json").exists():
            raise ConfigError(f"{path} is not a robot-app data store (no zarr.json); generate one with `robot-app data generate`")
        try:
            group = zarr.open_group(str(path), mode=mode)
        except Exception as exc:  # zarr raises several types for a damaged store
            raise ConfigError(f"{path} could not be opened as a data store: {exc}") from None
        version = group.attrs.get("format_version")
        if version != FORMAT_VERSION:
            raise ConfigError(f"{path} has data format {version}, this robot-app reads {FORMAT_VERSION}; regenerate it")
        return cls(path, group)

    def _truncate_to_committed(self) -> None:
        committed = self.committed
        for name in ("rgb", "mask", *_SCENE_FIELDS):
            arr = self.group[f"scenes/{name}"]
            if arr.shape[0] != committed["scenes"]:
                arr.resize((committed["scenes"], *arr.shape[1:]))
        for name in _SAMPLE_FIELDS:
            arr = self.group[f"samples/{name}"]
            if arr.shape[0] != committed["samples"]:
                arr.resize((committed["samples"], *arr.shape[1:]))

    # --- facts ---------------------------------------------------------------
    @property
    def attrs(self) -> dict:
        return dict(self.group.attrs)

    @property
    def cell_version(self) -> int:
        """Which simulated cell made the samples (mock_hardware.physics.CELL_VERSION)."""
        return int(self.attrs.get("cell", {}).get("version", UNRECORDED_CELL_VERSION))

    @property
    def committed(self) -> dict[str, int]:
        return dict(self.group.attrs["committed"])

    @property
    def image_shape(self) -> tuple[int, int]:
        shape = self.group["scenes/rgb"].shape
        return int(shape[1]), int(shape[2])

    @property
    def n_scenes(self) -> int:
        return self.committed["scenes"]

    @property
    def n_samples(self) -> int:
        return self.committed["samples"]

    def scene_seeds(self) -> set[int]:
        return set(int(s) for s in self.group["scenes/seed"][: self.n_scenes])

    # --- writing -------------------------------------------------------------
    def append_scene(self, scene: SceneRecord) -> None:
        committed = self.committed
        index = committed["scenes"]
        n = len(next(iter(scene.samples.values()))) if scene.samples else 0
        self.group["scenes/rgb"].append(scene.rgb[None])
        self.group["scenes/mask"].append(scene.mask[None])
        for name in _SCENE_FIELDS:
            self.group[f"scenes/{name}"].append(np.asarray([getattr(scene, name)], dtype=_SCENE_FIELDS[name][1]))
        self.group["samples/scene"].append(np.full(n, index, dtype="int64"))
        for name, (tail, dtype) in _SAMPLE_FIELDS.items():
            if name != "scene":
                # reshape: a scene whose pulls were all skipped has no rows,
                # and np.asarray([]) would lose the trailing dimensions.
                values = np.asarray(scene.samples[name], dtype=dtype).reshape(n, *tail)
                self.group[f"samples/{name}"].append(values)
        # Commit last: a crash before this line leaves rows that the next
        # open truncates.
        self.group.attrs["committed"] = {"scenes": index + 1, "samples": committed["samples"] + n}

    # --- reading -------------------------------------------------------------
    def read_samples(self) -> dict[str, np.ndarray]:
        n = self.n_samples
        return {name: self.group[f"samples/{name}"][:n] for name in _SAMPLE_FIELDS}

    def read_scenes(self, with_images: bool = True) -> dict[str, np.ndarray]:
        s = self.n_scenes
        out = {name: self.group[f"scenes/{name}"][:s] for name in _SCENE_FIELDS}
        if with_images:
            out["rgb"] = self.group["scenes/rgb"][:s]
            out["mask"] = self.group["scenes/mask"][:s]
        return out


def label_summary(store: DataStore, first_scenes: int | None = None, label: str = "coverage_delta") -> dict:
    """Counts and the label's distribution over the store's first ``first_scenes`` scenes (all by default)."""
    n = store.n_scenes if first_scenes is None else min(first_scenes, store.n_scenes)
    scenes, samples = store.read_scenes(with_images=False), store.read_samples()
    values = samples[label][samples["scene"] < n]
    difficulty = scenes["difficulty"][:n]
    return {
        "scenes": int(n),
        "pulls": int(len(values)),
        "hard_scenes": int(np.sum(difficulty == DIFFICULTY_CODES.index("hard"))),
        "mean": float(values.mean()) if len(values) else float("nan"),
        "sd": float(values.std()) if len(values) else float("nan"),
        "share_gain": float(np.mean(values > 0.005)) if len(values) else float("nan"),
        "share_loss": float(np.mean(values < -0.005)) if len(values) else float("nan"),
    }
