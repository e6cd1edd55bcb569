"""How well a checkpoint's score ranks the labelled pulls of a store's held-out states.

    python bench/score_ranking.py --store data/long_sleeve_expert --checkpoint policies/checkpoints/action_field.pt
    python bench/score_ranking.py --store data/long_sleeve_expert --config configs/sam_expert.toml \
        --sam-checkpoint runs/sam_expert/last.pt
    python bench/score_ranking.py --store data/long_sleeve_expert --store data/long_sleeve_align \
        --config configs/align_any.toml --checkpoint policies/checkpoints/action_field_align_any.pt

The share of held-out states whose best-scored labelled pull gains within 0.01 of the state's best, the mean
regret, and the same share for a pull drawn at random (what training reports each epoch, here for any model).
With an alignment config, the labels are IoU changes; a target-conditioned one also ranks towards each
state's random targets (states whose store kept the masks after each pull).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


from policies.checkpoint import load_checkpoint
from policies.store import DataStore
from policies.ranking import random_target_ranking, ranking, ranking_of
from policies.training_data import TrainingData
from policies.train_config import load_train_config


class HeuristicScore:
    """The heuristic's score map in the shape ``ranking`` asks of a network (it reads the mask only)."""

    training = False

    def __init__(self) -> None:
        from policies.heuristic import HeuristicPolicy

        self.policy = HeuristicPolicy()
        self.masks: np.ndarray | None = None

    def parameters(self):
        import torch

        yield torch.zeros(1)

    def eval(self):
        return self

    def train(self, mode: bool = True):
        return self

    def __call__(self, x):
        import torch

        rgb = x.permute(0, 2, 3, 1).numpy()
        # The garment is the non-background colour: the store's masks are what the heuristic reads.
        scores = [self.policy.act(None, self.masks[i]).field.score for i in range(len(rgb))]
        return {"score": torch.from_numpy(np.stack(scores))}


def sam_values(checkpoint: Path, data: TrainingData, states: np.ndarray):
    """(the spatial action map's values of a state's labelled pulls, their gains), state by state."""
    from drivers.types import CameraIntrinsics, Frame, PullAction
    from policies.spatial_action_map import load_sam_checkpoint

    policy = load_sam_checkpoint(checkpoint)
    h, w = data.mask.shape[1:]
    for state in states:
        rows = np.flatnonzero(data.raw_scene == state)
        # The store's image is the policy image: its pixels are the pulls' pixels.
        frame = Frame(data.rgb[state], np.zeros((h, w), np.float32), CameraIntrinsics(w, h, 1.0, 1.0, w / 2, h / 2), 0.0)
        pulls = [PullAction(*map(float, a), 0.0) for a in data.raw_action[rows]]
        yield policy.values_of(frame, pulls), data.raw_labels[rows]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, action="append", required=True, help="repeat for several")
    parser.add_argument("--config", type=Path, help="training config whose label, pruning and targets to use")
    parser.add_argument("--checkpoint", type=Path, help="an action-field checkpoint; omit for the heuristic's score")
    parser.add_argument("--sam-checkpoint", type=Path,
                        help="a spatial-action-map checkpoint instead: its value of each labelled pull, at the pull's "
                             "pixel of the copy it belongs to")
    parser.add_argument("--split", choices=("val", "all"), default="val")
    args = parser.parse_args()
    from robot_app.datagen import scene_target_bank, scene_targets

    config = load_train_config(args.config)
    data = TrainingData([DataStore.open(p) for p in args.store], config, scene_targets, scene_target_bank)
    states = np.unique(data.raw_scene)
    if args.split == "val":
        states = states[np.isin(data.scene_seed[states], data.val_seeds)]
    stores = ", ".join(map(str, args.store))
    held = "held-out " if args.split == "val" else ""
    if args.sam_checkpoint:
        r = ranking_of(sam_values(args.sam_checkpoint, data, states))
        print(f"{args.sam_checkpoint} on {r.states} {held}states of {stores} ({config.label}): best-valued pull "
              f"within 0.01 of the best on {r.within_001:.1%} (chance {r.chance_within_001:.1%}), "
              f"mean regret {r.regret:.4f}")
        return
    net = load_checkpoint(args.checkpoint, kind="action_field")[0] if args.checkpoint else HeuristicScore()
    if isinstance(net, HeuristicScore):
        net.masks = data.mask[states]
    r = ranking(net, data, states, batch=len(states))
    print(f"{args.checkpoint or 'the heuristic'} on {r.states} {held}states of {stores} ({config.label}): "
          f"best-scored pull within 0.01 of the best on {r.within_001:.1%} (chance {r.chance_within_001:.1%}), "
          f"mean regret {r.regret:.4f}")
    if data.random_target_variants:
        r = random_target_ranking(net, data, states)
        print(f"  towards random targets, {r.states} (state, target) pairs: within 0.01 of the best on "
              f"{r.within_001:.1%} (chance {r.chance_within_001:.1%}), mean regret {r.regret:.4f}")


if __name__ == "__main__":
    main()
