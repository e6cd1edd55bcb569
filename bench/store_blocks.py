"""Two blocks of an expert store's scene seeds side by side: what states they hold and how their pulls gain.

    python bench/store_blocks.py --store data/long_sleeve_expert_round2 --split-seed 4687 \
        --out results/benchmarks/store_blocks_round2.txt

Seeds below ``--split-seed`` are one block, the rest the other. Whether a model trained with the later block
ends worse than one trained without it can be the data (other states, other labels) or the training run's
draw; this says whether the data differ.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench.proposer_picks import mean_se
from policies.store import DIFFICULTY_CODES, PROPOSERS, ROLLOUTS, DataStore


def block_rows(scenes: dict, samples: dict, states: np.ndarray, label: str) -> list[str]:
    """One column of figures for the block of states ``states`` (row indices)."""
    pulls = np.isin(samples["scene"], states)
    gain = samples[label]
    steps = scenes["step"][states]
    best = np.array([gain[samples["scene"] == s].max() for s in states])
    rows = [f"{len(states)}", f"{len(np.unique(scenes['seed'][states]))}", f"{pulls.sum()}",
            f"{np.mean(steps):.2f}", " / ".join(f"{np.mean(scenes['rollout'][states] == k):.2f}" for k in range(len(ROLLOUTS))),
            " / ".join(f"{np.mean(scenes['difficulty'][states] == k):.2f}" for k in range(len(DIFFICULTY_CODES))),
            f"{scenes['coverage'][states].mean():.3f}", mean_se(gain[pulls]), f"{np.mean(gain[pulls] > 0.01):.3f}",
            mean_se(best)]
    rows += [mean_se(gain[pulls & (samples["proposer"] == k)]) if (pulls & (samples["proposer"] == k)).sum() > 1 else "—"
             for k in range(len(PROPOSERS))]
    return rows


def report(store_path: Path, split_seed: int, label: str) -> str:
    store = DataStore.open(store_path)
    scenes, samples = store.read_scenes(), store.read_samples()
    early = np.flatnonzero(scenes["seed"] < split_seed)
    late = np.flatnonzero(scenes["seed"] >= split_seed)
    if len(early) < 2 or len(late) < 2:
        raise SystemExit(f"--split-seed {split_seed} leaves fewer than two states on one side of {store_path}'s seeds "
                         f"({scenes['seed'].min()}-{scenes['seed'].max()})")
    names = ["labelled states", "scene seeds", "labelled pulls", "mean step of a state",
             f"reached by ({' / '.join(ROLLOUTS)})", f"crumple ({' / '.join(DIFFICULTY_CODES)})",
             "coverage of a state", f"{label} of a pull", "share of pulls above 0.01", "a state's best pull"]
    names += [f"pulls by {name}" for name in PROPOSERS]
    columns = [block_rows(scenes, samples, early, label), block_rows(scenes, samples, late, label)]
    lines = [f"{store_path}, label {label}", "",
             f"| | seeds < {split_seed} | seeds ≥ {split_seed} |", "| --- | --- | --- |"]
    lines += [f"| {name} | {a} | {b} |" for name, a, b in zip(names, *columns)]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--store", type=Path, required=True)
    parser.add_argument("--split-seed", type=int, required=True)
    parser.add_argument("--label", default="coverage_delta")  # what the smoothing recipe trains on
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    text = report(args.store, args.split_seed, args.label)
    print(text)
    if args.out:
        args.out.write_text(f"$ python bench/store_blocks.py --store {args.store} --split-seed {args.split_seed} "
                            f"--label {args.label}\n\n{text}\n")


if __name__ == "__main__":
    main()
