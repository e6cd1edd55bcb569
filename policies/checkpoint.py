"""Checkpoint files: the network's weights (fp16 to ship), its config, provenance."""

from __future__ import annotations

import zipfile
from pathlib import Path

import torch

from drivers.errors import PolicyError
from policies.network import ActionFieldNet, NetworkConfig

CHECKPOINT_FORMAT = 1


def save_checkpoint(path: Path, net: ActionFieldNet, extra: dict | None = None, half: bool = False, optimizer=None) -> None:
    state = net.state_dict()
    if half:
        state = {k: (v.half() if v.is_floating_point() else v) for k, v in state.items()}
    payload = {"format": CHECKPOINT_FORMAT, "network": net.config.to_dict(), "model": state, "extra": extra or {}}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint under the real name


def load_checkpoint(path: Path) -> tuple[ActionFieldNet, dict]:
    """The network (float32, eval mode) and the whole payload."""
    path = Path(path)
    if not path.exists():
        raise PolicyError(f"checkpoint {path} does not exist; train one with `robot-app train` or pass --checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise PolicyError(f"checkpoint {path} is truncated or not a checkpoint ({exc}); copy or train it again") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT or "model" not in payload:
        raise PolicyError(
            f"checkpoint {path} is not a robot-app action-field checkpoint of format {CHECKPOINT_FORMAT}; "
            "retrain it with this version"
        )
    try:
        net = ActionFieldNet(NetworkConfig.from_dict(payload["network"]))
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in payload["model"].items()})
    except (TypeError, RuntimeError, KeyError) as exc:
        raise PolicyError(f"checkpoint {path} does not match this network ({str(exc)[:200]}); retrain it") from None
    net.eval()
    return net, payload
