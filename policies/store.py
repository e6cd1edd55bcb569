"""The training-data store: Zarr, chunked, compressed, appendable, resumable.

Layout (one group):
  scenes/rgb       (S, H, W, 3) uint8   the image each scene's pulls start from
  scenes/mask      (S, H, W)    bool    garment mask (the simulator's own)
  scenes/seed      (S,)         int64   scene seed (garment size + crumple)
  scenes/category  (S,)         int8    index into mock_hardware.garments.CATEGORIES
  scenes/difficulty(S,)         int8    index into DIFFICULTY_CODES
  scenes/coverage  (S,)         float32 coverage before any pull
  scenes/iou       (S,)         float32 IoU with the category's target mask
  scenes/step      (S,)         int8    actions taken since the crumple (0: a fresh crumple)
  scenes/rollout   (S,)         int8    index into ROLLOUTS: which policy took those actions
  scenes/target    (S, H, W)    bool    the category's alignment target (paper's pose); stores made
                                        before it lack it
  scenes/height    (S, H, W)    uint16  optional: height above the table from the depth image, 0.1 mm
                                        units (read in metres)
  samples/scene    (N,)         int64   row in scenes/*
  samples/action   (N, 4)       float32 x_px, y_px, theta_rad, distance_px (policy image)
  samples/coverage_delta (N,)   float32 change of the garment's projected area over its flat area
                                        (counts cloth slid out of the camera's view)
  samples/view_coverage_delta (N,) float32 label for smoothing: change of the coverage the camera sees
                                        (the simulator's own mask), what a trial is scored by; stores
                                        made before Dec 18 lack it and read NaN
  samples/iou_delta      (N,)   float32 label for alignment
  samples/slid_m   (N,)         float32 distance the tip actually slid
  samples/contact  (N,)         bool
  samples/proposer (N,)         int8    index into PROPOSERS: where the pull came from
  samples/after_mask (N, H, W)  bool    optional: the garment mask after the pull, so that IoU labels
                                        for any other target can be computed later
A "scene" row is one labelled state; one crumple seed may give several
(states along one rollout). Format 1 stores (no step, rollout, proposer)
read as fresh crumples with random pulls.
Rows are committed seed by seed: ``attrs['committed']`` holds the scene
and sample counts of the last complete scene; opening the store for
appending truncates anything beyond (a generation killed mid-scene).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zarr

from drivers.errors import ConfigError

# The physics that made data written before files recorded it (mock_hardware/physics.py PHYSICS_VERSION).
UNRECORDED_PHYSICS_VERSION = 1
_RESTORE = ("restore the folder (a store committed to this repository: `git checkout -- {path}`) or generate it "
            "again into another --out")


def recorded_physics_version(record: dict) -> int:
    """The physics version a store's attributes, a checkpoint's data section or an evaluation's
    ``config.json`` records as ``physics_version``.

    Files written before that name keep it as ``cell_version`` (evaluations, checkpoints) or
    ``cell.version`` (stores), and files older still have none: version 1.
    """
    for value in (record.get("physics_version"), record.get("cell_version"), (record.get("cell") or {}).get("version")):
        if value is not None:
            return int(value)
    return UNRECORDED_PHYSICS_VERSION
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
DIFFICULTY_CODES = ("hard", "easy", "flat")
# Who took the actions before a labelled state, and who proposed a labelled pull.
ROLLOUTS = ("none", "oracle", "action_field", "heuristic")
PROPOSERS = ("random", "action_field", "heuristic")

_SCENE_FIELDS = {
    "seed": ((), "int64"),
    "category": ((), "int8"),
    "difficulty": ((), "int8"),
    "coverage": ((), "float32"),
    "iou": ((), "float32"),
    "step": ((), "int8"),
    "rollout": ((), "int8"),
}
_SAMPLE_FIELDS = {
    "scene": ((), "int64"),
    "action": ((4,), "float32"),
    "coverage_delta": ((), "float32"),
    "view_coverage_delta": ((), "float32"),
    "iou_delta": ((), "float32"),
    "slid_m": ((), "float32"),
    "contact": ((), "bool"),
    "proposer": ((), "int8"),
}
HEIGHT_UNIT_M = 1e-4  # scenes/height counts tenths of a millimetre: a cloth layer is about 1 mm
# What a field reads as in a store made before it existed (format 1, or before Dec 18 for the in-view label).
_V1_DEFAULTS = {"step": 0, "rollout": 0, "proposer": 0, "view_coverage_delta": np.nan}
# Zarr skips writing a chunk that is all fill value and reads a missing one as fill value, so a lost chunk file
# would read as zeros (black images), silently. The store writes every chunk (append_scenes), and opening checks
# that these arrays have a file for each chunk of their committed rows (stores written before every chunk was
# kept hold rendered images and real pulls, never a chunk of zeros, so they pass too).
_ALWAYS_STORED = ("scenes/rgb", "scenes/mask", "samples/action")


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
    step: int = 0
    rollout: int = 0
    target: np.ndarray | None = None  # (H, W) bool
    after_masks: np.ndarray | None = None  # (n, H, W) bool, in stores made with after masks
    height: np.ndarray | None = None  # (H, W) float32 metres above the table, in stores made with heights


class DataStore:
    def __init__(self, path: Path, group: zarr.Group, view: dict[str, int] | None = None) -> None:
        self.path = Path(path)
        self.group = group
        self._view = view  # the committed counts of a read-only view of the first scenes (see first_scenes)

    # --- opening -------------------------------------------------------------
    @classmethod
    def create_or_open(cls, path: Path, height: int, width: int, attrs: dict,
                       after_masks: bool = False, heights: bool = False) -> "DataStore":
        path = Path(path)
        if (path / "zarr.json").exists():
            store = cls.open(path, mode="a")
            if store.image_shape != (height, width):
                raise ConfigError(
                    f"{path} holds {store.image_shape[1]}x{store.image_shape[0]} images, not {width}x{height}; "
                    "use another --out or the same resolution"
                )
            if store.has_heights != heights:
                raise ConfigError(f"{path} {'keeps' if store.has_heights else 'has no'} height maps; resume it "
                                  f"{'with' if store.has_heights else 'without'} --heights or choose another --out")
            store._truncate_to_committed()
            return store
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise ConfigError(f"{path} is not a data store (no zarr.json) and is not an empty folder; choose another "
                              "--out or empty it")
        # Built beside its place and moved in whole, so that a reader (or a resumed run after a crash) never
        # finds a zarr.json without its format and counts.
        path.parent.mkdir(parents=True, exist_ok=True)
        building = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        try:
            cls._build_empty(building, height, width, attrs, after_masks, heights)
            building.replace(path)  # an empty folder at the path is replaced; rename is atomic on one filesystem
        except BaseException:
            shutil.rmtree(building, ignore_errors=True)
            raise
        return cls(path, zarr.open_group(str(path), mode="a"))

    @staticmethod
    def _build_empty(path: Path, height: int, width: int, attrs: dict, after_masks: bool, heights: bool) -> None:
        group = zarr.open_group(str(path), mode="w")
        chunk = 64
        group.create_array("scenes/rgb", shape=(0, height, width, 3), chunks=(chunk, height, width, 3), dtype="uint8")
        group.create_array("scenes/mask", shape=(0, height, width), chunks=(chunk, height, width), dtype="bool")
        group.create_array("scenes/target", shape=(0, height, width), chunks=(chunk, height, width), dtype="bool")
        if after_masks:
            group.create_array("samples/after_mask", shape=(0, height, width), chunks=(256, height, width), dtype="bool")
        if heights:
            group.create_array("scenes/height", shape=(0, height, width), chunks=(chunk, height, width), dtype="uint16")
        for name, (tail, dtype) in _SCENE_FIELDS.items():
            group.create_array(f"scenes/{name}", shape=(0, *tail), chunks=(4096, *tail), dtype=dtype)
        for name, (tail, dtype) in _SAMPLE_FIELDS.items():
            group.create_array(f"samples/{name}", shape=(0, *tail), chunks=(4096, *tail), dtype=dtype)
        group.attrs.update({**attrs, "format_version": FORMAT_VERSION, "committed": {"scenes": 0, "samples": 0}})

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
        if version not in READABLE_VERSIONS:
            raise ConfigError(f"{path} has data format {version}, this robot-app reads {READABLE_VERSIONS}; regenerate it")
        if version != FORMAT_VERSION and mode != "r":
            raise ConfigError(f"{path} has data format {version}; this robot-app only reads it: write new samples "
                              "to another --out")
        store = cls(path, group)
        store._check_chunks_present()
        return store

    def _check_chunks_present(self) -> None:
        committed = self.committed
        missing = []
        for name in _ALWAYS_STORED:
            arr = self.group[name]
            rows = committed["scenes" if name.startswith("scenes/") else "samples"]
            for i in range(math.ceil(rows / arr.chunks[0])):
                key = arr.metadata.chunk_key_encoding.encode_chunk_key((i, *[0] * (arr.ndim - 1)))
                if not (self.path / name / key).exists():
                    missing.append(f"{name}/{key}")
        if missing:
            raise ConfigError(f"{self.path} is damaged: {len(missing)} chunk file(s) of its committed rows are "
                              f"missing ({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}), which would "
                              f"read as zeros; {_RESTORE.format(path=self.path)}")

    @property
    def format_version(self) -> int:
        return int(self.group.attrs.get("format_version"))

    @property
    def has_targets(self) -> bool:
        return "scenes/target" in self.group

    @property
    def has_after_masks(self) -> bool:
        return "samples/after_mask" in self.group

    @property
    def has_heights(self) -> bool:
        return "scenes/height" in self.group

    def _image_arrays(self) -> list[str]:
        """The per-scene images this store has: always rgb and mask, then those of the options it was made with."""
        return ["rgb", "mask", *(["target"] if self.has_targets else []), *(["height"] if self.has_heights else [])]

    def _sample_arrays(self) -> list[str]:
        """The sample fields this store has arrays for (a store keeps the fields of the code that made it)."""
        return [name for name in _SAMPLE_FIELDS if f"samples/{name}" in self.group]

    def _truncate_to_committed(self) -> None:
        committed = self.committed
        for name in (*self._image_arrays(), *_SCENE_FIELDS):
            arr = self.group[f"scenes/{name}"]
            if arr.shape[0] != committed["scenes"]:
                arr.resize((committed["scenes"], *arr.shape[1:]))
        for name in (*self._sample_arrays(), *(["after_mask"] if self.has_after_masks else [])):
            arr = self.group[f"samples/{name}"]
            if arr.shape[0] != committed["samples"]:
                arr.resize((committed["samples"], *arr.shape[1:]))

    # --- facts ---------------------------------------------------------------
    @property
    def attrs(self) -> dict:
        return dict(self.group.attrs)

    @property
    def physics_version(self) -> int:
        """Which physics made the samples (mock_hardware.physics.PHYSICS_VERSION)."""
        return recorded_physics_version(self.attrs)

    @property
    def committed(self) -> dict[str, int]:
        return dict(self._view) if self._view is not None else dict(self.group.attrs["committed"])

    def first_scenes(self, n: int) -> "DataStore":
        """A read-only view of the store as it was when it held ``n`` scenes (a store only grows, each scene's
        samples appended after it): what a resumed training read when it began."""
        committed = self.committed
        if n > committed["scenes"]:
            raise ConfigError(f"{self.path} holds {committed['scenes']} scenes, fewer than the {n} a run trained on: "
                              "it is not the store that run began with")
        scene_of_sample = self.group["samples/scene"][: committed["samples"]]
        view = {"scenes": n, "samples": int(np.searchsorted(scene_of_sample, n))}
        return DataStore(self.path, zarr.open_group(str(self.path), mode="r"), view=view)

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
        self.append_scenes([scene])

    def append_scenes(self, scenes: list[SceneRecord]) -> None:
        """Append several labelled states (one seed's rollout) and commit them together."""
        with zarr.config.set({"array.write_empty_chunks": True}):  # every chunk a file: see _ALWAYS_STORED
            self._append_scenes(scenes)

    def _append_scenes(self, scenes: list[SceneRecord]) -> None:
        committed = self.committed
        index, total = committed["scenes"], committed["samples"]
        sample_fields = [name for name in self._sample_arrays() if name != "scene"]
        for scene in scenes:
            n = len(next(iter(scene.samples.values()))) if scene.samples else 0
            self.group["scenes/rgb"].append(scene.rgb[None])
            self.group["scenes/mask"].append(scene.mask[None])
            if self.has_targets:
                target = scene.target if scene.target is not None else np.zeros_like(scene.mask)
                self.group["scenes/target"].append(target[None])
            if self.has_after_masks:
                if scene.after_masks is None or len(scene.after_masks) != n:
                    raise ValueError("this store keeps the mask after every pull; the scene has none for its pulls")
                self.group["samples/after_mask"].append(scene.after_masks.reshape(n, *scene.mask.shape))
            if self.has_heights:
                if scene.height is None:
                    raise ValueError("this store keeps a height map of every scene; the scene has none")
                units = np.clip(np.round(scene.height / HEIGHT_UNIT_M), 0, np.iinfo(np.uint16).max)
                self.group["scenes/height"].append(units.astype(np.uint16)[None])
            for name in _SCENE_FIELDS:
                self.group[f"scenes/{name}"].append(np.asarray([getattr(scene, name)], dtype=_SCENE_FIELDS[name][1]))
            self.group["samples/scene"].append(np.full(n, index, dtype="int64"))
            for name in sample_fields:
                tail, dtype = _SAMPLE_FIELDS[name]
                # reshape: a scene whose pulls were all skipped has no rows,
                # and np.asarray([]) would lose the trailing dimensions.
                raw = scene.samples.get(name, np.full(n, _V1_DEFAULTS.get(name, 0)))
                self.group[f"samples/{name}"].append(np.asarray(raw, dtype=dtype).reshape(n, *tail))
            index, total = index + 1, total + n
        # Commit last: a crash before this line leaves rows that the next
        # open truncates, so a seed is in the store whole or not at all.
        self.group.attrs["committed"] = {"scenes": index, "samples": total}

    # --- reading -------------------------------------------------------------
    def rows(self, name: str, n: int) -> np.ndarray:
        """The first ``n`` rows of array ``name`` (e.g. "scenes/mask"); a chunk that does not decode is a clear error."""
        try:
            return self.group[name][:n]
        except (RuntimeError, ValueError, OSError) as exc:  # numcodecs raises RuntimeError for a corrupt chunk
            raise ConfigError(f"{self.path}: {name} could not be read ({exc}); {_RESTORE.format(path=self.path)}") from None

    def _read(self, kind: str, fields: dict, n: int) -> dict[str, np.ndarray]:
        out = {}
        for name, (tail, dtype) in fields.items():
            if f"{kind}/{name}" in self.group:
                out[name] = self.rows(f"{kind}/{name}", n)
            else:  # a format-1 store
                out[name] = np.full((n, *tail), _V1_DEFAULTS[name], dtype=dtype)
        return out

    def read_samples(self) -> dict[str, np.ndarray]:
        return self._read("samples", _SAMPLE_FIELDS, self.n_samples)

    def read_scenes(self, with_images: bool = True) -> dict[str, np.ndarray]:
        s = self.n_scenes
        out = self._read("scenes", _SCENE_FIELDS, s)
        if with_images:
            out["rgb"] = self.rows("scenes/rgb", s)
            out["mask"] = self.rows("scenes/mask", s)
            if self.has_targets:
                out["target"] = self.rows("scenes/target", s)
            if self.has_heights:
                out["height"] = self.rows("scenes/height", s).astype(np.float32) * np.float32(HEIGHT_UNIT_M)
        return out

    def read_after_masks(self) -> np.ndarray:
        if not self.has_after_masks:
            raise ConfigError(f"{self.path} keeps no masks after its pulls; generate with --after-masks")
        return self.rows("samples/after_mask", self.n_samples)


def label_summary(store: DataStore, first_scenes: int | None = None, label: str = "coverage_delta") -> dict:
    """Counts and the label's distribution over the store's first ``first_scenes`` scenes (all by default)."""
    n = store.n_scenes if first_scenes is None else min(first_scenes, store.n_scenes)
    scenes, samples = store.read_scenes(with_images=False), store.read_samples()
    values = samples[label][samples["scene"] < n]
    difficulty = scenes["difficulty"][:n]
    return {
        "seeds": int(len(np.unique(scenes["seed"][:n]))),
        "rollouts": {name: int(np.sum(scenes["rollout"][:n] == i)) for i, name in enumerate(ROLLOUTS)},
        "steps": np.bincount(scenes["step"][:n].astype(int)).tolist() if n else [],
        "scenes": int(n),
        "pulls": int(len(values)),
        "hard_scenes": int(np.sum(difficulty == DIFFICULTY_CODES.index("hard"))),
        "flat_scenes": int(np.sum(difficulty == DIFFICULTY_CODES.index("flat"))),
        "mean": float(values.mean()) if len(values) else float("nan"),
        "sd": float(values.std()) if len(values) else float("nan"),
        "share_gain": float(np.mean(values > 0.005)) if len(values) else float("nan"),
        "share_loss": float(np.mean(values < -0.005)) if len(values) else float("nan"),
    }
