"""How well does a score predict the gain of a pull? Measured on labelled store pulls.

For every labelled pull of the chosen scenes: its realised coverage gain,
the action field's score at its start pixel (mirror-averaged, as the policy
acts), and the heuristic's score there (defined on a band inside the rim
only). Prints the correlation of each score with the gain over all pulls,
over those aimed near outward (from the garment's centroid through the
start), and over those aimed near the field's own direction — the pulls the
policy would make.

    python bench/score_signal.py --store data/long_sleeve_expert --first-scene 408
    python bench/score_signal.py --checkpoint runs/exp_G/last.pt --first-scene 408

Use scenes the checkpoint did not train on (the shipped model saw the first
408 scenes of ``data/long_sleeve_expert``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from policies.action_field import DEFAULT_CHECKPOINT, ActionFieldPolicy
from policies.heuristic import HeuristicPolicy
from policies.store import DataStore

NEAR = np.cos(np.radians(45.0))


def pull_scores(store: DataStore, first_scene: int, policy: ActionFieldPolicy) -> np.ndarray:
    """Rows (gain, cos to outward, cos to the field, field score, heuristic score or nan)."""
    scenes, samples = store.read_scenes(), store.read_samples()
    if policy.reads_height and "height" not in scenes:
        raise SystemExit(f"{store.path} keeps no height maps and this model reads them: give a store made with "
                         "`robot-app data expert --heights`")
    heuristic = HeuristicPolicy()
    rows = []
    for i in range(first_scene, store.n_scenes):
        rgb, mask = scenes["rgb"][i], scenes["mask"][i]
        if not mask.any():
            continue
        maps = policy.maps(rgb, scenes["height"][i] if policy.reads_height else None)
        heuristic_score = heuristic.act(None, mask).field.score  # it reads the mask only, no frame
        ys, xs = np.nonzero(mask)
        cy, cx = ys.mean(), xs.mean()
        for j in np.flatnonzero(samples["scene"] == i):
            x, y, theta, _ = samples["action"][j]
            r, c = int(np.clip(round(y), 0, mask.shape[0] - 1)), int(np.clip(round(x), 0, mask.shape[1] - 1))
            field_theta = np.arctan2(maps["sin"][r, c], maps["cos"][r, c])
            h = heuristic_score[r, c]
            rows.append((samples["coverage_delta"][j], np.cos(theta - np.arctan2(y - cy, x - cx)),
                         np.cos(theta - field_theta), maps["score"][r, c], h if h > -1 else np.nan))
    return np.array(rows, dtype=float)


def _corr(a: np.ndarray, b: np.ndarray) -> str:
    ok = np.isfinite(a) & np.isfinite(b)
    return f"{np.corrcoef(a[ok], b[ok])[0, 1]:+.3f} ({ok.sum()})" if ok.sum() > 2 else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=Path("data/long_sleeve_expert"))
    parser.add_argument("--first-scene", type=int, default=408, help="first scene index to use")
    parser.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    store = DataStore.open(args.store)
    rows = pull_scores(store, args.first_scene, ActionFieldPolicy.from_checkpoint(args.checkpoint))
    gain, outward, along, field_score, heuristic_score = rows.T
    print(f"{args.store}, scenes {args.first_scene}-{store.n_scenes - 1}, {args.checkpoint}")
    print("pulls                         n     mean gain  corr(field score, gain) (n)  corr(heuristic score, gain) (n)")
    for name, sel in (("all", np.ones(len(rows), bool)), ("aimed near outward", outward > NEAR),
                      ("aimed near the field", along > NEAR)):
        print(f"{name:<24} {sel.sum():6d}  {gain[sel].mean():+.4f}     {_corr(field_score[sel], gain[sel]):<28} "
              f"{_corr(heuristic_score[sel], gain[sel])}")


if __name__ == "__main__":
    main()
