"""Running a policy network: torch, or OpenVINO on the CPU's matrix units.

Torch trains the networks and stays the fallback. OpenVINO runs the same
network, converted from the torch module with ``openvino.convert_model``
and saved beside its checkpoint (``<checkpoint>.openvino/``), keyed by the
checkpoint's content hash so that a retrained checkpoint never runs a stale
conversion. On a CPU with bf16 matrix units (AMX) it computes in bf16,
elsewhere in f32. int8 (NNCF post-training quantisation on store images) is
an option for benchmarks: on the shipped network it moves the score map
by ~0.13, far more than the scores of a garment differ (docs/benchmarks.md).

Each batch size is compiled as its own static-shape model: OpenVINO's
dynamic shapes cost ~10 % on this network.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from drivers.errors import ConfigError, PolicyError

BACKENDS = ("auto", "openvino", "torch")
PRECISIONS = ("auto", "bf16", "f32", "int8")

Outputs = dict[str, np.ndarray]


def openvino_available() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    if backend == "auto":
        return "openvino" if openvino_available() else "torch"
    if backend == "openvino" and not openvino_available():
        raise ConfigError("--backend openvino needs OpenVINO: pip install openvino (or use --backend torch)")
    return backend


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def cpu_has_bf16() -> bool:
    """Asked of the CPU plugin once per process (each ov.Core() costs a plugin load)."""
    import openvino as ov

    return "BF16" in ov.Core().get_property("CPU", "OPTIMIZATION_CAPABILITIES")


class TorchRunner:
    """The torch module itself (float32); outputs as numpy."""

    backend = "torch"
    precision = "f32"

    def __init__(self, net: torch.nn.Module) -> None:
        self.net = net

    @torch.inference_mode()
    def __call__(self, x: np.ndarray) -> Outputs | np.ndarray:
        t = torch.from_numpy(np.ascontiguousarray(x)).contiguous(memory_format=torch.channels_last)
        out = self.net(t)
        return {k: v.numpy() for k, v in out.items()} if isinstance(out, dict) else out.numpy()


class OpenVINORunner:
    """The network converted once per (weights, batch, input type), cached on disk, compiled for this CPU."""

    backend = "openvino"

    def __init__(self, net: torch.nn.Module, weights_id: str, cache_dir: Path, threads: int | None = None,
                 precision: str = "auto", calibration: Callable[[], Sequence[np.ndarray]] | None = None,
                 variant: str = "") -> None:
        import openvino as ov

        if precision not in PRECISIONS:
            raise ConfigError(f"unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}")
        if precision == "int8" and calibration is None:
            raise ConfigError("int8 needs calibration images (a data store)")
        self.net, self.weights_id, self.cache_dir = net, weights_id, Path(cache_dir)
        self.precision = ("bf16" if cpu_has_bf16() else "f32") if precision == "auto" else precision
        self.threads = threads or torch.get_num_threads()
        self.calibration = calibration
        self.variant = variant  # names graphs of one checkpoint that differ in more than the input (e.g. "mirror4")
        self._core = ov.Core()
        self._compiled: dict[tuple, object] = {}
        self._names: list[str] | None = None

    def model_path(self, shape: tuple[int, ...], dtype: np.dtype) -> Path:
        quantised = "_int8" if self.precision == "int8" else ""
        shape_tag = "x".join(str(s) for s in shape)
        variant = f"_{self.variant}" if self.variant else ""
        return self.cache_dir / f"{self.weights_id}{variant}_{shape_tag}_{np.dtype(dtype).name}{quantised}.xml"

    def _model(self, shape: tuple[int, ...], dtype: np.dtype):
        import openvino as ov

        path = self.model_path(shape, dtype)
        if path.exists():
            try:
                return self._core.read_model(path)
            except RuntimeError:
                pass  # a cache file cut short: convert again
        example = torch.zeros(shape, dtype=torch.from_numpy(np.zeros(1, dtype)).dtype)
        with torch.inference_mode():
            module = copy.deepcopy(self.net).to(memory_format=torch.contiguous_format)
            model = ov.convert_model(module, example_input=example,
                                     input=[ov.PartialShape(list(shape))])
        if self.precision == "int8":
            import nncf

            images = [np.asarray(i, dtype) for i in self.calibration()]
            n = shape[0]  # batches shaped like the model's static input
            batches = [np.stack(images[i : i + n]) for i in range(0, len(images) - n + 1, n)]
            model = nncf.quantize(model, nncf.Dataset(batches), subset_size=len(batches))
        self._save(model, path)
        return model

    def _save(self, model, path: Path) -> None:
        import openvino as ov

        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            for stale in path.parent.glob("*.xml"):  # conversions of other weights
                if not stale.name.startswith(self.weights_id):
                    stale.unlink(missing_ok=True)
                    stale.with_suffix(".bin").unlink(missing_ok=True)
            tmp = path.with_name(f".{os.getpid()}_{path.name}")
            ov.save_model(model, tmp, compress_to_fp16=False)
            os.replace(tmp.with_suffix(".bin"), path.with_suffix(".bin"))
            os.replace(tmp, path)
        except OSError:
            pass  # a read-only install: convert again next time

    def _compiled_for(self, x: np.ndarray):
        key = (x.shape, x.dtype.str)
        if key not in self._compiled:
            model = self._model(x.shape, x.dtype)
            # int8 keeps its non-quantised layers in bf16 where the CPU has it.
            hint = "bf16" if self.precision in ("bf16", "int8") and cpu_has_bf16() else "f32"
            self._compiled[key] = self._core.compile_model(model, "CPU", {
                "INFERENCE_PRECISION_HINT": hint, "INFERENCE_NUM_THREADS": self.threads,
                "PERFORMANCE_HINT": "LATENCY"}).create_infer_request()
            # A dict of maps (the action field) or one map (the spatial action map, whose output has no name).
            self._names = [o.get_any_name() for o in model.outputs] if len(model.outputs) > 1 else None
        return self._compiled[key]

    def __call__(self, x: np.ndarray) -> Outputs | np.ndarray:
        request = self._compiled_for(np.ascontiguousarray(x))
        request.infer(np.ascontiguousarray(x))
        outs = [request.get_output_tensor(i).data.copy() for i in range(len(request.model_outputs))]
        if self._names is None:
            return outs[0]
        return dict(zip(self._names, outs))


def make_runner(net: torch.nn.Module, backend: str = "auto", checkpoint: Path | None = None,
                threads: int | None = None, precision: str = "auto",
                calibration: Callable[[], Sequence[np.ndarray]] | None = None,
                variant: str = "") -> TorchRunner | OpenVINORunner:
    """The runner for ``net`` (loaded from ``checkpoint``, whose hash keys the OpenVINO cache; ``variant`` tells
    apart graphs built around the same weights)."""
    backend = resolve_backend(backend)
    if backend == "torch":
        if precision not in ("auto", "f32"):
            raise ConfigError(f"the torch backend runs in f32, not {precision}; use --backend openvino")
        return TorchRunner(net)
    if checkpoint is None:
        # A network not from a file (tests, training): key the cache by its weights.
        digest = hashlib.sha256()
        for value in net.state_dict().values():
            digest.update(value.detach().cpu().numpy().tobytes())
        weights_id, cache = digest.hexdigest()[:16], Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
        cache = cache / "robot-app" / "openvino"
    else:
        checkpoint = Path(checkpoint)
        weights_id, cache = file_digest(checkpoint), checkpoint.with_name(checkpoint.name + ".openvino")
    try:
        return OpenVINORunner(net, weights_id, cache, threads, precision, calibration, variant)
    except RuntimeError as exc:  # OpenVINO found no usable CPU plugin
        raise PolicyError(f"OpenVINO could not run here ({exc}); use --backend torch") from None
