"""bench/average_checkpoints.py: a weight average of checkpoints of one network."""

from __future__ import annotations

import pytest
import torch

from bench.average_checkpoints import average_payloads, parse_weights


def _payload(value: float, network: dict | None = None) -> dict:
    model = {"conv.weight": torch.full((2, 2), value, dtype=torch.float16),
             "bn.num_batches_tracked": torch.tensor(int(value * 10))}
    return {"format": 1, "kind": "action_field", "network": network or {"width": 128}, "model": model,
            "extra": {"epoch": int(value)}, "optimizer": {"state": {}}}


def test_the_average_weighs_each_floating_tensor_and_keeps_the_last_ones_metadata():
    out = average_payloads([_payload(1.0), _payload(3.0)], [0.75, 0.25])
    assert torch.allclose(out["model"]["conv.weight"].float(), torch.full((2, 2), 1.5))
    assert out["model"]["conv.weight"].dtype == torch.float16
    assert int(out["model"]["bn.num_batches_tracked"]) == 30
    assert out["extra"] == {"epoch": 3} and "optimizer" not in out


def test_several_checkpoints_are_averaged_equally_by_default():
    payloads = [_payload(v) for v in (1.0, 2.0, 3.0, 6.0)]
    out = average_payloads(payloads, parse_weights(None, len(payloads)))
    assert torch.allclose(out["model"]["conv.weight"].float(), torch.full((2, 2), 3.0))


def test_checkpoints_of_different_networks_are_refused():
    with pytest.raises(ValueError, match="network configuration"):
        average_payloads([_payload(1.0), _payload(2.0), _payload(3.0, network={"width": 64})], [0.3, 0.3, 0.4])


@pytest.mark.parametrize("text", ["0.5", "0.5,0.6", "1.5,-0.5", "half,half"])
def test_weights_that_do_not_give_each_checkpoint_a_share_summing_to_one_are_refused(text: str):
    with pytest.raises(ValueError, match="sum to 1"):
        parse_weights(text, 2)
