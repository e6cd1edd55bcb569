"""Checkpoint files: the network's weights (fp16 to ship), its config, provenance."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

from drivers.errors import PolicyError
from policies.ensemble import ActionFieldEnsemble
from policies.network import NetworkConfig
from policies.registry import NETWORKS, network_class, network_kind_of

CHECKPOINT_FORMAT = 1


KINDS = tuple(NETWORKS)


def save_checkpoint(path: Path, net, extra: dict | None = None, half: bool = False, optimizer=None) -> None:
    """``net``: an ActionFieldNet, an ActionFieldEnsemble or a SpatialActionMapNet (the kind is recorded)."""
    state = net.state_dict()
    if half:
        state = {k: (v.half() if v.is_floating_point() else v) for k, v in state.items()}
    ensemble = isinstance(net, ActionFieldEnsemble)
    payload = {"format": CHECKPOINT_FORMAT, "kind": "action_field" if ensemble else network_kind_of(net),
               "network": net.config.to_dict(), "model": state, "extra": extra or {}}
    if ensemble:
        payload["members"] = len(net.members)
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint under the real name


def read_payload(path: Path) -> dict:
    """A checkpoint file's payload (weights, network config, provenance), checked to be robot-app's."""
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"checkpoint {path} does not exist; train one with `robot-app train` or pass --checkpoint")
    try:
        # weights_only: a checkpoint is tensors and plain data; unpickling anything else could run its code.
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise PolicyError(f"checkpoint {path} holds more than weights and plain data, or is not a checkpoint "
                          f"({str(exc).splitlines()[0][:160]}); it was not loaded: use a checkpoint robot-app wrote") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, UnicodeDecodeError, IndexError,
            KeyError, TypeError, AttributeError) as exc:
        raise PolicyError(f"checkpoint {path} is truncated or not a checkpoint ({str(exc)[:160]}); copy or train it again") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT or "model" not in payload:
        raise PolicyError(
            f"checkpoint {path} is not a robot-app action-field checkpoint of format {CHECKPOINT_FORMAT}; "
            "retrain it with this version"
        )
    return payload


def load_checkpoint(path: Path, kind: str | None = None) -> tuple:
    """The network (float32, eval mode) and the whole payload; ``kind`` refuses the other kind."""
    payload = read_payload(path)
    found = payload.get("kind", "action_field")
    if kind is not None and found != kind:
        raise PolicyError(f"checkpoint {path} holds a {found} network, not a {kind} one; pass the right --checkpoint")
    try:
        config = NetworkConfig.from_dict(payload["network"])
        members = int(payload.get("members", 0))
        net = (ActionFieldEnsemble([network_class(found)(config) for _ in range(members)]) if members
               else network_class(found)(config))
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()})
    except (TypeError, ValueError, RuntimeError, KeyError) as exc:
        raise PolicyError(f"checkpoint {path} does not match this network ({str(exc)[:200]}); retrain it") from None
    net.eval()
    return net, payload


def takes_target(path: Path) -> bool:
    """Whether the checkpoint at ``path`` is an action field that takes its alignment target as an input."""
    # The network's config says it; no need to build the network.
    return bool(read_payload(path).get("network", {}).get("target_input", False))


def trained_task(path: Path) -> str | None:
    """The task the checkpoint at ``path`` was trained for, read from its training label ("smooth" or
    "align"); None when its payload does not say (an older file)."""
    label = read_payload(path).get("extra", {}).get("train_config", {}).get("label")
    if label is None:
        return None
    return "align" if label == "iou_delta" else "smooth"


def task_mismatch_note(path: Path, task: str) -> str | None:
    """A line for the user when a checkpoint trained for one task is run on the other (allowed: it is how a
    model is tried on the other task, but rarely what was meant)."""
    trained = trained_task(path)
    if trained is None or trained == task:
        return None
    scored = "the IoU with a target" if trained == "align" else "coverage"
    return (f"note: {path} was trained for --task {trained} (its score predicts the change of {scored}); "
            f"this run is --task {task}")
