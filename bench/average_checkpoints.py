"""Average the weights of two action-field checkpoints of one lineage (a "model soup").

    python bench/average_checkpoints.py --a policies/checkpoints/action_field.pt --b runs/state_three/last.pt \
        --out runs/soup_shipped_three/last.pt

Both must share the network configuration; floating-point tensors are averaged (``--weight`` is b's share),
integer ones (BatchNorm's batch counters) are taken from b. The result has b's metadata, no optimizer state,
and loads wherever a training checkpoint does (``--checkpoint`` of `robot-app eval`). docs/expert_data.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from drivers.errors import PolicyError
from policies.checkpoint import read_payload


def average_payloads(a: dict, b: dict, weight_b: float) -> dict:
    """(1 - weight_b) * a + weight_b * b, tensor by tensor, in b's dtypes and with b's metadata."""
    if a["kind"] != b["kind"] or a["network"] != b["network"]:
        raise ValueError("the checkpoints differ in kind or network configuration: they cannot be averaged")
    if a["model"].keys() != b["model"].keys():
        raise ValueError("the checkpoints hold different tensors: they cannot be averaged")
    model = {}
    for name, tb in b["model"].items():
        ta = a["model"][name]
        if tb.is_floating_point():
            model[name] = ((1 - weight_b) * ta.float() + weight_b * tb.float()).to(tb.dtype)
        else:
            model[name] = tb
    out = {k: v for k, v in b.items() if k != "optimizer"}
    out["model"] = model
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--a", type=Path, required=True)
    parser.add_argument("--b", type=Path, required=True)
    parser.add_argument("--weight", type=float, default=0.5, help="b's share of the average, in [0, 1]")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if not 0.0 <= args.weight <= 1.0:
        raise SystemExit(f"--weight must lie in [0, 1], not {args.weight}")
    try:
        a, b = read_payload(args.a), read_payload(args.b)  # checked to be robot-app's, loaded as weights only
    except PolicyError as error:
        raise SystemExit(str(error)) from None
    try:
        averaged = average_payloads(a, b, args.weight)
    except ValueError as error:
        raise SystemExit(f"{args.a} and {args.b}: {error}") from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(averaged, args.out)
    print(f"wrote {args.out}: {1 - args.weight:.2f} x {args.a} + {args.weight:.2f} x {args.b}")


if __name__ == "__main__":
    main()
