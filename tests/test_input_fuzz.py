"""Malformed input files: every refusal is a robot-app error that names the file, never a traceback.

600 inputs in all, made from valid files by seeded mutations: truncation,
byte flips, wrong types, missing and unknown keys, huge and non-finite
numbers, and plain junk.
"""

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from calibration.calibration_file import CellCalibration
from calibration.plane import TablePlane
from drivers.errors import RobotAppError
from drivers.types import CameraIntrinsics
from mock_hardware.garments import load_outline_file
from policies.action_field import DEFAULT_CHECKPOINT
from policies.checkpoint import load_checkpoint
from robot_app.cell_config import RealCellConfig
from trials.record import read_record

PER_KIND = 120
ODD_VALUES = [None, True, "five", -1, 0, 1e308, -1e308, float("nan"), float("inf"), [], {}, [1, 2], "", "\u0000",
              10**30, [[0, 0]] * 3, {"x": 1}]


def _mutate_tree(value, rng: np.random.Generator):
    """One random change somewhere inside a JSON-like value."""
    if isinstance(value, dict) and value:
        key = list(value)[int(rng.integers(len(value)))]
        out = dict(value)
        choice = rng.random()
        if choice < 0.25:
            del out[key]
        elif choice < 0.4:
            out[f"unknown_{int(rng.integers(100))}"] = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
        elif choice < 0.7:
            out[key] = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
        else:
            out[key] = _mutate_tree(out[key], rng)
        return out
    if isinstance(value, list) and value:
        out = list(value)
        i = int(rng.integers(len(out)))
        if rng.random() < 0.3:
            del out[i]
        else:
            out[i] = _mutate_tree(out[i], rng) if rng.random() < 0.5 else ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
        return out
    return ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]


def _mutate_text(text: str, rng: np.random.Generator) -> bytes:
    data = bytearray(text.encode())
    choice = rng.random()
    if choice < 0.3:
        return bytes(data[: int(rng.integers(len(data)))])  # cut short
    if choice < 0.55:
        for _ in range(int(rng.integers(1, 8))):
            data[int(rng.integers(len(data)))] = int(rng.integers(256))  # flipped bytes
        return bytes(data)
    if choice < 0.7:
        return rng.bytes(int(rng.integers(1, 2048)))  # junk
    return text.replace("=", "== ", 1).encode() if rng.random() < 0.5 else (text + "\n[[[").encode()


def _variants(valid_tree, as_text, rng: np.random.Generator, count: int) -> list[bytes]:
    out = []
    for i in range(count):
        if i % 2:
            out.append(_mutate_text(as_text(valid_tree), rng))
        else:
            tree = valid_tree
            for _ in range(int(rng.integers(1, 4))):
                tree = _mutate_tree(tree, rng)
            try:
                out.append(as_text(tree).encode())
            except (ValueError, TypeError):  # not expressible in the format: junk instead
                out.append(rng.bytes(64))
    return out


def _check(load, path: Path, payloads: list[bytes]) -> int:
    refused = 0
    for payload in payloads:
        path.write_bytes(payload)
        try:
            load(path)
        except RobotAppError as exc:
            assert path.name in str(exc), f"{type(exc).__name__} does not name {path.name}: {exc}"
            refused += 1
        except Exception as exc:  # noqa: BLE001 - anything else is the failure this test looks for
            pytest.fail(f"{path.name} with {payload[:80]!r} raised {type(exc).__name__}: {exc}")
    return refused


def _toml(tree: dict) -> str:
    lines = []
    for section, values in tree.items():
        if not isinstance(values, dict):
            lines.append(f"{section} = {json.dumps(values)}")
            continue
        lines.append(f"[{section}]")
        for key, value in values.items():
            if value is None or (isinstance(value, float) and not math.isfinite(value)) or isinstance(value, dict):
                value = str(value)
            lines.append(f"{key} = {json.dumps(value)}")
    return "\n".join(lines) + "\n"


def test_malformed_garment_files(tmp_path):
    rng = np.random.default_rng(1)
    valid = {"name": "shirt", "polygon_m": [[0, 0], [0.4, 0], [0.4, 0.5], [0.2, 0.6], [0, 0.5]]}
    refused = _check(lambda p: load_outline_file(p, max_extent_m=(1.2, 0.9)), tmp_path / "garment.json",
                     _variants(valid, json.dumps, rng, PER_KIND))
    assert refused > PER_KIND // 2


def test_malformed_cell_configs(tmp_path):
    rng = np.random.default_rng(2)
    valid = {"camera": {"serial": "123"}, "arm": {"ip": "10.0.0.2", "press_force_n": 4.0,
                                                  "workspace_lo": [-0.4, -0.8, 0.0], "workspace_hi": [0.4, -0.3, 0.3]},
             "calibration": {"file": "c.json"}, "segmentation": {"background": "b.npz"}}

    def load(path):
        cell = RealCellConfig.load(path)
        cell.arm_config()
        cell.camera_config()

    refused = _check(load, tmp_path / "cell.toml", _variants(valid, _toml, rng, PER_KIND))
    assert refused > PER_KIND // 2


def test_malformed_calibration_files(tmp_path):
    rng = np.random.default_rng(3)
    valid = CellCalibration("1", "ur", "eye_to_hand", np.eye(4), CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0),
                            TablePlane()).to_json()
    refused = _check(CellCalibration.load, tmp_path / "calibration.json", _variants(valid, json.dumps, rng, PER_KIND))
    assert refused > PER_KIND // 2


def test_malformed_trial_records_are_read_line_by_line(tmp_path):
    rng = np.random.default_rng(4)
    folder = tmp_path / "trial"
    folder.mkdir()
    lines = [{"kind": "start", "trial_id": "x"}, {"kind": "step", "step": 0, "coverage": 0.4, "timings_ms": {"policy": 1.0}},
             {"kind": "step", "step": 1, "coverage": 0.5}, {"kind": "end", "stop_reason": "done"}]
    as_text = lambda tree: "\n".join(json.dumps(entry) for entry in tree) + "\n"  # noqa: E731
    for payload in _variants(lines, as_text, rng, PER_KIND):
        (folder / "trial.jsonl").write_bytes(payload)
        record = read_record(folder)  # never raises for a damaged line
        assert all(isinstance(s["coverage"], (int, float)) for s in record.steps)


def test_malformed_checkpoints(tmp_path):
    rng = np.random.default_rng(5)
    good = DEFAULT_CHECKPOINT.read_bytes()
    payloads = []
    for i in range(PER_KIND):
        choice = i % 4
        if choice == 0:
            payloads.append(good[: int(rng.integers(len(good)))])
        elif choice == 1:
            data = bytearray(good)
            for _ in range(16):
                data[int(rng.integers(len(data)))] = int(rng.integers(256))
            payloads.append(bytes(data))
        elif choice == 2:
            payloads.append(pickle.dumps(_mutate_tree({"format": 1, "kind": "action_field", "network": {}, "model": {}}, rng)))
        else:
            path = tmp_path / "made.pt"
            torch.save(_mutate_tree({"format": 2, "kind": "action_field", "network": {"width": 128}, "model": {},
                                     "extra": {}}, rng), path)
            payloads.append(path.read_bytes())
    # Cut short, plain pickles and foreign payloads are all refused; a flipped byte inside the
    # tensor data may load as other weights (the format has no checksum), but never as a traceback.
    flipped = payloads[1::4]
    others = [p for i, p in enumerate(payloads) if i % 4 != 1]
    _check(load_checkpoint, tmp_path / "model.pt", flipped)
    assert _check(load_checkpoint, tmp_path / "model.pt", others) == len(others)
