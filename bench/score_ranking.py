"""How well a checkpoint's score ranks the labelled pulls of a store's held-out states.

    python bench/score_ranking.py --store data/long_sleeve_expert --checkpoint policies/checkpoints/action_field.pt
    python bench/score_ranking.py --store data/long_sleeve_expert --config configs/sam_expert.toml \
        --sam-checkpoint runs/sam_expert/last.pt
    python bench/score_ranking.py --store data/long_sleeve_expert --store data/long_sleeve_align \
        --config configs/align_any.toml --checkpoint policies/checkpoints/action_field_align_any.pt
    python bench/score_ranking.py --store data/long_sleeve_expert --store data/long_sleeve_expert_view \
        --store data/long_sleeve_expert_round2 --config configs/experiments/field_score.toml --mirror-average \
        --split unseen --checkpoint policies/checkpoints/action_field.pt \
        --checkpoint policies/checkpoints/candidates/action_field_three_stores.pt

The share of held-out states whose best-scored labelled pull gains within 0.01 of the state's best, the mean
regret, and the same share for a pull drawn at random (what training reports each epoch, here for any model).
With an alignment config, the labels are IoU changes; a target-conditioned one also ranks towards each
state's random targets (states whose store kept the masks after each pull).

Several ``--checkpoint``s: each is ranked alone, then their averaged outputs (an ensemble). ``--split unseen``:
the states none of them trained on (each checkpoint's recorded validation seeds, the scenes a store gained after
it was trained and the stores it never saw), so models trained on different data compare on the same states.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from policies.action_field import MirrorAveraged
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


class AveragedFields(torch.nn.Module):
    """Several action fields as one: each output map averaged over the members."""

    def __init__(self, nets: list[torch.nn.Module]) -> None:
        super().__init__()
        self.nets = torch.nn.ModuleList(nets)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        outs = [net(x) for net in self.nets]
        return {key: sum(out[key] for out in outs) / len(outs) for key in outs[0]}


class Mirrored(torch.nn.Module):
    """The policy's mirror average (``MirrorAveraged``, one image at a time) on a batch."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.mirrored = MirrorAveraged(net)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"score": torch.cat([self.mirrored(x[i : i + 1])["score"] for i in range(len(x))])}


def unseen_states(data: TrainingData, stores: list[Path], scene_counts: list[int],
                  trained_on: dict[str, dict]) -> np.ndarray:
    """The states of ``data`` (read from ``stores``, holding ``scene_counts`` states each) that none of the
    checkpoints trained on, from the data record each keeps (``trained_on``: name -> its ``extra["data"]``)."""
    first = np.cumsum([0] + scene_counts[:-1])  # each store's first state in ``data``
    states = np.unique(data.raw_scene)
    unseen = np.ones(len(states), bool)
    for name, record in trained_on.items():
        if "validation_seeds" not in record:
            raise SystemExit(f"{name} records no validation seeds: it cannot say which states it did not see")
        names = [Path(s.strip()) for s in record.get("store", "").split(",") if s.strip()]
        per_store = record.get("scenes_per_store")
        seen = np.zeros(len(states), bool)
        for k, store in enumerate(stores):
            if store not in names:
                continue
            # Without per-store counts (older checkpoints), all of a store it names counts as seen.
            limit = per_store[names.index(store)] if per_store else scene_counts[k]
            seen |= (states >= first[k]) & (states < first[k] + limit)
        seen &= ~np.isin(data.scene_seed[states], record["validation_seeds"])
        unseen &= ~seen
    return states[unseen]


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
    parser.add_argument("--checkpoint", type=Path, action="append",
                        help="an action-field checkpoint (repeat: each alone, then their average); omit for the "
                             "heuristic's score")
    parser.add_argument("--sam-checkpoint", type=Path,
                        help="a spatial-action-map checkpoint instead: its value of each labelled pull, at the pull's "
                             "pixel of the copy it belongs to")
    parser.add_argument("--split", choices=("val", "all", "unseen"), default="val",
                        help="val: this data's held-out seeds; unseen: the states no --checkpoint trained on")
    parser.add_argument("--mirror-average", action="store_true",
                        help="rank by the mirror-averaged maps the policy runs (default: the one-image pass)")
    args = parser.parse_args()
    from robot_app.datagen import scene_target_bank, scene_targets

    config = load_train_config(args.config)
    opened = [DataStore.open(p) for p in args.store]
    scene_counts = [store.n_scenes for store in opened]  # before reading: a store may grow under a generator
    data = TrainingData(opened, config, scene_targets, scene_target_bank)
    # Each checkpoint read once: its network, and the record of the data it trained on.
    loaded = {str(path): load_checkpoint(path, kind="action_field") for path in args.checkpoint or []}
    states = np.unique(data.raw_scene)
    if args.split == "val":
        states = states[np.isin(data.scene_seed[states], data.val_seeds)]
    elif args.split == "unseen":
        if not args.checkpoint:
            raise SystemExit("--split unseen needs the --checkpoint(s) whose unseen states to rank")
        states = unseen_states(data, args.store, scene_counts,
                               {name: payload["extra"].get("data", {}) for name, (_, payload) in loaded.items()})
    stores = ", ".join(map(str, args.store))
    held = {"val": "held-out ", "unseen": "unseen ", "all": ""}[args.split]
    if args.sam_checkpoint:
        r = ranking_of(sam_values(args.sam_checkpoint, data, states))
        print(f"{args.sam_checkpoint} on {r.states} {held}states of {stores} ({config.label_name}): best-valued pull "
              f"within 0.01 of the best on {r.within_001:.1%} (chance {r.chance_within_001:.1%}), "
              f"mean regret {r.regret:.4f}")
        return
    if not args.checkpoint:
        net = HeuristicScore()
        net.masks = data.mask[states]
        # One batch: the heuristic reads the masks of the batch's states by position.
        report(net, "the heuristic", data, states, f"{held}states of {stores} ({config.label_name})", batch=max(len(states), 1))
        return
    candidates = [(name, net) for name, (net, _) in loaded.items()]
    nets = [net for _, net in candidates]
    if len(nets) > 1:
        candidates.append(("their average", AveragedFields(nets)))
    view = "mirror-averaged" if args.mirror_average else "one-image pass"
    for name, net in candidates:
        report(Mirrored(net) if args.mirror_average else net, name, data, states,
               f"{held}states of {stores} ({config.label_name}, {view})")


def report(net, name: str, data: TrainingData, states: np.ndarray, where: str, batch: int = 32) -> None:
    r = ranking(net, data, states, batch=batch)
    print(f"{name} on {r.states} {where}: best-scored pull within 0.01 of the best on {r.within_001:.1%} "
          f"(chance {r.chance_within_001:.1%}), mean regret {r.regret:.4f}", flush=True)
    if data.random_target_variants:
        r = random_target_ranking(net, data, states)
        print(f"  towards random targets, {r.states} (state, target) pairs: within 0.01 of the best on "
              f"{r.within_001:.1%} (chance {r.chance_within_001:.1%}), mean regret {r.regret:.4f}")


if __name__ == "__main__":
    main()
