"""Training speed and losses in fp32 and under bf16 autocast, on the same store's states, interleaved.

    python bench/train_precision.py --store data/long_sleeve_expert --states 64 --repeats 3 --threads 1

Each repeat runs one training pass over the same states in each precision, from the same weights (the
real training step: `policies/train._epoch`, grouped by scene, with augmentation), then the loss of the
same network on the held-out states in each. Interleaving keeps the two under the same load from
whatever else the machine runs.
"""

from __future__ import annotations

import argparse
import copy
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from policies.network import ActionFieldNet, NetworkConfig
from policies.spatial_action_map import StackConfig
from policies.store import DataStore
from policies.train import _epoch
from policies.train_config import load_train_config
from policies.training_data import TrainingData


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=Path("data/long_sleeve_expert"))
    parser.add_argument("--config", type=Path, default=Path("configs/experiments/field_score.toml"))
    parser.add_argument("--states", type=int, default=64, help="training states (images) per timed pass")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = load_train_config(args.config, {"threads": args.threads})
    store = DataStore.open(args.store)
    data = TrainingData([store], config)
    groups = data.groups(data.train_idx)[: args.states]
    idx = np.concatenate(groups)
    net = ActionFieldNet(NetworkConfig(width=store.image_shape[1], height=store.image_shape[0]))
    seconds: dict[bool, list[float]] = {False: [], True: []}
    for repeat in range(args.repeats):
        for bf16 in (False, True):
            trained = copy.deepcopy(net)
            optimizer = torch.optim.AdamW(trained.parameters(), lr=config.lr, weight_decay=config.weight_decay)
            t0 = time.perf_counter()
            _epoch(trained, data, idx, replace(config, bf16=bf16), optimizer, np.random.default_rng(repeat), StackConfig())
            seconds[bf16].append((time.perf_counter() - t0) / len(groups))
        net = trained  # the next repeat starts from a network that has trained a little
    val = {bf16: _epoch(net, data, data.val_idx, replace(config, bf16=bf16), None, np.random.default_rng(0),
                        StackConfig())["total"] for bf16 in (False, True)}
    fp32, bf16 = np.median(seconds[False]), np.median(seconds[True])
    print(f"{args.store}: {len(groups)} states ({len(idx)} labelled pulls) a pass, {args.repeats} passes each, "
          f"{args.threads} thread(s)")
    print(f"training step, per state: fp32 {fp32 * 1000:.0f} ms, bf16 autocast {bf16 * 1000:.0f} ms "
          f"(median; {fp32 / bf16:.2f}x)")
    print(f"held-out loss of the same network ({len(np.unique(data.scene[data.val_idx]))} states): "
          f"fp32 {val[False]:.5f}, bf16 {val[True]:.5f} ({(val[True] - val[False]) / val[False]:+.2%})")


if __name__ == "__main__":
    main()
