"""Each policy's own pick against the other's, state by state, from an expert store's labelled pulls.

    python bench/proposer_picks.py --store data/long_sleeve_expert --out results/benchmarks/proposer_picks.txt

At every labelled state the expert generator ran the action field's best-scored pulls and the heuristic's
(in their order, best first) from the same snapshot, beside uniform ones. A policy's first pull is the one it
would have executed there (its length clipped into the action field's range, as every candidate of the
generator's oracle is), so the two firsts' gains, paired by state, compare the two policies one decision
at a time, on the states trials reach (the store's rollouts), with far more decisions than trials give. The
gain of each rank says whether a policy's order among its own best pulls means anything.

    python bench/proposer_picks.py --store data/long_sleeve_align_expert_r2 --score-of policies/checkpoints/action_field_align.pt --task align

says instead whether the network's best score at a state tells how much its pick there gains (a stop rule on
the score would need it to).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from policies.action_field import DEFAULT_CHECKPOINT
from policies.inference import file_digest
from policies.store import PROPOSERS, ROLLOUTS, DataStore

STEP_BANDS = ((0, 0), (1, 3), (4, 9))
LATE_BANDS = ((10, 19), (20, 35))


def bands_for(steps: np.ndarray) -> tuple[tuple[int, int], ...]:
    """All states, then the bands of actions before them; an alignment store's rollouts run to 36 actions, so its
    later states get bands of their own."""
    if steps.max() <= 9:
        return ((0, 9), *STEP_BANDS)
    return ((0, int(steps.max())), *STEP_BANDS, *LATE_BANDS)


def pulls_by_state(samples: dict[str, np.ndarray], n_scenes: int) -> list[np.ndarray]:
    """Each labelled state's pull indices, in the order they were proposed."""
    order = np.argsort(samples["scene"], kind="stable")
    bounds = np.searchsorted(samples["scene"][order], np.arange(n_scenes + 1))
    return [order[bounds[row] : bounds[row + 1]] for row in range(n_scenes)]


def mean_se(values: np.ndarray) -> str:
    return f"{values.mean():+.4f} ± {values.std(ddof=1) / np.sqrt(len(values)):.4f}"


def report(store_path: Path, label: str) -> list[str]:
    store = DataStore.open(store_path)
    scenes, samples = store.read_scenes(), store.read_samples()
    if label not in samples or not np.isfinite(samples[label]).any():
        labels = sorted(k for k, v in samples.items() if k.endswith("_delta") and np.isfinite(v).any())
        raise SystemExit(f"{store_path} has no {label!r} label; choose one of {labels}")
    field, heuristic, uniform = (PROPOSERS.index(n) for n in ("action_field", "heuristic", "random"))
    by_rank: dict[int, list[list[float]]] = {field: [], heuristic: []}
    firsts, steps, rollouts, best, uniform_mean = [], [], [], [], []
    for row, rows in enumerate(pulls_by_state(samples, store.n_scenes)):
        who, gain = samples["proposer"][rows], samples[label][rows]
        for proposer, ranks in by_rank.items():
            for k, g in enumerate(gain[who == proposer]):
                ranks.extend([] for _ in range(k + 1 - len(ranks)))
                ranks[k].append(float(g))
        if (who == field).any() and (who == heuristic).any():
            firsts.append((gain[who == field][0], gain[who == heuristic][0]))
            steps.append(int(scenes["step"][row]))
            rollouts.append(int(scenes["rollout"][row]))
            best.append(gain.max())
            uniform_mean.append(gain[who == uniform].mean() if (who == uniform).any() else np.nan)
    pairs, steps, rollouts = np.asarray(firsts), np.asarray(steps), np.asarray(rollouts)
    proposer_sha = store.attrs.get("generation", {}).get("checkpoint_sha256", "unrecorded")
    lines = [f"{store_path}, label {label}: {len(pairs)} states with both policies' pulls; the action field's "
             f"proposals by checkpoint {proposer_sha}{' (the shipped one)' if proposer_sha == file_digest(DEFAULT_CHECKPOINT) else ''}",
             "", "| states | step | action field's pick | heuristic's pick | paired difference | the state's best pull |",
             "| --- | --- | --- | --- | --- | --- |"]
    best = np.asarray(best)
    for lo, hi in bands_for(steps):
        sel = (steps >= lo) & (steps <= hi)
        if sel.sum() > 1:
            a, h = pairs[sel, 0], pairs[sel, 1]
            lines.append(f"| {sel.sum()} | {lo}-{hi} | {mean_se(a)} | {mean_se(h)} | {mean_se(a - h)} | {mean_se(best[sel])} |")
    # The network's own rollouts reach its trial states, but without the trial's repeat rule (a pull that
    # gained too little is not tried again where it was): there its first pick may be one a trial would skip.
    lines += ["", "| states | reached by | action field's pick | heuristic's pick | paired difference |",
              "| --- | --- | --- | --- | --- |"]
    for code, name in enumerate(ROLLOUTS):
        sel = rollouts == code
        if sel.sum() > 1:
            a, h = pairs[sel, 0], pairs[sel, 1]
            lines.append(f"| {sel.sum()} | {'a fresh crumple' if name == 'none' else name + ' rollout'} | {mean_se(a)} | "
                         f"{mean_se(h)} | {mean_se(a - h)} |")
    lines += ["", "Mean gain by rank among a policy's own pulls (1 = the one it executes):"]
    for proposer, ranks in by_rank.items():
        lines.append(f"  {PROPOSERS[proposer]:<13} " + "  ".join(f"{k + 1}: {mean_se(np.asarray(r))}" for k, r in enumerate(ranks) if len(r) > 1))
    lines.append(f"  the state's best of all its pulls {np.mean(best):+.4f}, the uniform pulls' mean {np.nanmean(uniform_mean):+.4f}")
    return lines


def score_check(store_path: Path, checkpoint: Path, task: str) -> list[str]:
    """Does the network's best score at a state say how much its pick there gains? (It proposed the store's
    action-field pulls when ``checkpoint`` is the generation's.) By band of actions before the state."""
    from policies.registry import make_policy

    policy = make_policy("action_field", checkpoint=checkpoint, task=task)
    store = DataStore.open(store_path)
    scenes, samples = store.read_scenes(), store.read_samples()
    label = "iou_delta" if task == "align" else "coverage_delta"
    field = PROPOSERS.index("action_field")
    tops, gains, steps = [], [], []
    for row, rows in enumerate(pulls_by_state(samples, store.n_scenes)):
        mine = rows[samples["proposer"][rows] == field]
        if not len(mine):
            continue
        if task == "align":
            policy.set_target(scenes["target"][row])
        height = scenes["height"][row] if "height" in scenes and policy.reads_height else None
        tops.append(float(policy.maps(scenes["rgb"][row], height)["score"][scenes["mask"][row]].max()))
        gains.append(float(samples[label][mine[0]]))
        steps.append(int(scenes["step"][row]))
    tops, gains, steps = np.asarray(tops), np.asarray(gains), np.asarray(steps)
    lines = [f"{store_path}: the best score of {checkpoint.name} at each state against the {label} of its pick",
             "| actions before | states | mean best score | mean gain of the pick | correlation |", "| --- " * 5 + "|"]
    for lo, hi in bands_for(steps):
        sel = (steps >= lo) & (steps <= hi)
        if sel.sum() > 2:
            lines.append(f"| {lo}-{hi} | {sel.sum()} | {tops[sel].mean():.4f} | {gains[sel].mean():+.4f} | "
                         f"{np.corrcoef(tops[sel], gains[sel])[0, 1]:+.2f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--store", type=Path, action="append", required=True)
    parser.add_argument("--label", default="coverage_delta")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--score-of", type=Path, metavar="CHECKPOINT",
                        help="instead: how well this network's best score at a state tells its pick's gain there")
    parser.add_argument("--task", choices=("smooth", "align"), default="smooth", help="with --score-of")
    args = parser.parse_args()
    if args.score_of:
        lines = [line for store in args.store for line in [*score_check(store, args.score_of, args.task), ""]]
        command = f"--score-of {args.score_of} --task {args.task}"
    else:
        lines = [line for store in args.store for line in [*report(store, args.label), ""]]
        command = f"--label {args.label}"
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(f"$ python bench/proposer_picks.py {' '.join(f'--store {s}' for s in args.store)} {command}\n\n{text}")


if __name__ == "__main__":
    main()
