"""Average the weights of action-field checkpoints of one lineage (a "model soup").

    python bench/average_checkpoints.py --from policies/checkpoints/action_field.pt --from runs/state_three/last.pt \
        --out runs/soup_shipped_three/last.pt

All must share the network configuration; floating-point tensors are averaged (uniformly, or by ``--weights``),
integer ones (BatchNorm's batch counters) are taken from the last. The result has the last one's metadata plus
``extra["averaged_from"]`` (each member's path, share, seed and data), no optimizer state, and loads wherever a
training checkpoint does (``--checkpoint`` of `robot-app eval`, ``--from`` of `robot-app export-checkpoint`, whose
model card then lists the members).
Averaging only makes sense for runs fine-tuned from one start (docs/expert_data.md); runs from different
first weights are averaged by `robot-app export-checkpoint --from A --from B` instead (an ensemble of outputs).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Sequence

import torch

from drivers.errors import PolicyError
from policies.checkpoint import read_payload
from policies.ensemble import run_facts


def average_payloads(payloads: Sequence[dict], weights: Sequence[float], names: Sequence[str]) -> dict:
    """sum_i weights[i] * payloads[i], tensor by tensor, in the last one's dtypes and with its metadata;
    ``names`` (where each payload was read) go into the record of the members."""
    if len(payloads) < 2 or not len(payloads) == len(weights) == len(names):
        raise ValueError("give at least two checkpoints and one weight each")
    last = payloads[-1]
    for other in payloads[:-1]:
        if other["kind"] != last["kind"] or other["network"] != last["network"]:
            raise ValueError("the checkpoints differ in kind or network configuration: they cannot be averaged")
        if other["model"].keys() != last["model"].keys():
            raise ValueError("the checkpoints hold different tensors: they cannot be averaged")
    model = {}
    for name, tensor in last["model"].items():
        if tensor.is_floating_point():
            mean = sum(w * p["model"][name].float() for w, p in zip(weights, payloads))
            model[name] = mean.to(tensor.dtype)
        else:
            model[name] = tensor
    out = {k: v for k, v in last.items() if k != "optimizer"}
    out["model"] = model
    # The training metadata is the last member's alone: the card must say whose weights went in.
    out["extra"] = {**last.get("extra", {}), "averaged_from": [
        {"from": name, "share": weight, **run_facts(payload)}
        for name, weight, payload in zip(names, weights, payloads)]}
    return out


def parse_weights(text: str | None, count: int) -> list[float]:
    """Uniform when not given; otherwise one share per checkpoint, each in [0, 1], summing to 1."""
    if text is None:
        return [1.0 / count] * count
    problem = ValueError(f"--weights needs {count} shares in [0, 1] that sum to 1, not {text!r}")
    try:
        weights = [float(w) for w in text.split(",")]
    except ValueError:
        raise problem from None
    if len(weights) != count or any(not 0.0 <= w <= 1.0 for w in weights) or not math.isclose(sum(weights), 1.0):
        raise problem
    return weights


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--from", dest="sources", type=Path, action="append", required=True,
                        help="a checkpoint (give two or more)")
    parser.add_argument("--weights", help="comma-separated shares, one per --from, summing to 1 (default: equal)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if len(args.sources) < 2:
        raise SystemExit("give at least two --from checkpoints to average")
    try:
        weights = parse_weights(args.weights, len(args.sources))
    except ValueError as error:
        raise SystemExit(str(error)) from None
    try:
        payloads = [read_payload(p) for p in args.sources]  # checked to be robot-app's, loaded as weights only
    except PolicyError as error:
        raise SystemExit(str(error)) from None
    try:
        averaged = average_payloads(payloads, weights, [str(p) for p in args.sources])
    except ValueError as error:
        raise SystemExit(f"{', '.join(map(str, args.sources))}: {error}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(averaged, args.out)
    print(f"wrote {args.out}: " + " + ".join(f"{w:.2f} x {p}" for w, p in zip(weights, args.sources)))


if __name__ == "__main__":
    main()
