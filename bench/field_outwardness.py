"""Rim outwardness of action-field checkpoints on the last scenes of a store.

The same measure training records per epoch on its held-out scenes
(``policies.map_figure.edge_outwardness``), here for any checkpoints on
one fixed set of scenes so that they compare:

    python bench/field_outwardness.py policies/checkpoints/action_field.pt runs/x/last.pt
"""

from __future__ import annotations

import argparse

import torch

from policies.checkpoint import load_checkpoint
from policies.map_figure import edge_outwardness, predict_maps
from policies.store import DataStore


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--data", default="data/long_sleeve_expert")
    parser.add_argument("--scenes", type=int, default=40, help="the store's last N scenes")
    args = parser.parse_args()
    torch.set_num_threads(1)
    scenes = DataStore.open(args.data).read_scenes()
    rgb, mask = scenes["rgb"][-args.scenes:], scenes["mask"][-args.scenes:]
    for path in args.checkpoints:
        net, _ = load_checkpoint(path, kind="action_field")
        value = edge_outwardness(predict_maps(net, rgb), mask)
        print(f"{path}: rim outwardness {value:+.3f} on the last {len(rgb)} scenes of {args.data}")


if __name__ == "__main__":
    main()
