"""Several action fields of one architecture run as one network whose maps are the members' mean.

Training runs of one recipe on one store can end far apart in trials at level
losses (docs/expert_data.md); the mean of their fields averages out what each
run learned by chance. It is one module, so the mirror average, the batch-norm
folding and the OpenVINO conversion treat it as they treat one network.
"""

from __future__ import annotations

import torch
from torch import nn

from drivers.errors import PolicyError
from policies.network import ActionFieldNet


class ActionFieldEnsemble(nn.Module):
    def __init__(self, members: list[ActionFieldNet]) -> None:
        super().__init__()
        if len(members) < 2:
            raise PolicyError("an ensemble needs at least two action fields")
        config = members[0].config
        for i, member in enumerate(members[1:], start=1):
            if member.config != config:
                raise PolicyError(f"member {i} of the ensemble has another network config than member 0 "
                                  f"({member.config} against {config}); ensemble models of one architecture")
        self.config = config
        self.members = nn.ModuleList(members)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        outputs = [member(x) for member in self.members]
        # cos and sin are averaged as a vector: the policy takes the angle of the mean.
        return {key: torch.stack([out[key] for out in outputs]).mean(0) for key in outputs[0]}


def ensemble_of_checkpoints(loaded: list[tuple]) -> tuple[ActionFieldEnsemble, list[dict]]:
    """The ensemble of loaded ``(net, payload)`` checkpoints, and what each member's card line says of it."""
    if any(payload.get("kind", "action_field") != "action_field" or payload.get("members") for _, payload in loaded):
        raise PolicyError("an ensemble is made of single action-field checkpoints")
    return ActionFieldEnsemble([net for net, _ in loaded]), [run_facts(payload) for _, payload in loaded]


def run_facts(payload: dict) -> dict:
    """What a card says of one member of an ensemble or a weight average: its training run's seed, ranking
    weight, data and start."""
    extra = payload.get("extra", {})
    config = extra.get("train_config", {})
    return {"seed": config.get("seed"), "lambda_rank": config.get("loss", {}).get("lambda_rank"),
            "samples": extra.get("data", {}).get("samples"), "init_from": extra.get("init_from")}
