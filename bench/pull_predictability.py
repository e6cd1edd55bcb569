"""Can a state's best pull be told from the image? Rankers of an expert store's labelled pulls, state by state.

    python bench/pull_predictability.py --store data/long_sleeve_expert --out results/benchmarks/pull_predictability.txt

Each labelled state of the store holds K pulls with their true coverage gains. On held-out states (30 % of the
seeds by default; a trained --checkpoint must not have seen them: training holds out 10 %, the same draw, so
give --val-fraction 0.1 for a model trained on the store) every ranker picks one pull per state; the table gives how often it is within 0.01 of the state's best
and the mean gain of what it picks, among all K pulls and among the action field's own proposals only (the
choice the policy's score has to make). Rankers: single geometric features of the pull (how radially outward
it points, the heuristic's score at its start, ...), gradient boosting on all of them (needs scikit-learn,
not a dependency of the project: `pip install scikit-learn`), and the score of each --checkpoint at the
pull's start pixel (one-image pass). A store made with height maps (`robot-app data expert --heights`) adds
features of the cloth's height above the table under the pull and a boosting row that sees them too: whether
the depth image tells more of a pull's gain than the colour image's outline does. ``--label iou_delta`` ranks an
alignment store's pulls by their IoU change with the scene's target, with features of the pull relative to the
target; ``--steps`` and ``--rollout`` keep only the held-out states reached after so many actions, or by whom.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from policies.heuristic import HeuristicPolicy
from policies.store import PROPOSERS, ROLLOUTS, DataStore
from policies.training_data import held_out

FEATURES = ("radius", "outwardness", "length", "depth", "heuristic_score", "end_on_garment", "path_on_garment",
            "brightness")
HEIGHT_FEATURES = ("height_at_start", "height_range_near_start", "max_height_on_path", "height_at_end")
TARGET_FEATURES = ("toward_target", "start_outside_target", "end_in_target", "start_to_target")


def pull_features(scenes: dict[str, np.ndarray], samples: dict[str, np.ndarray]) -> np.ndarray:
    """(N, len(FEATURES)): lengths in units of the garment's equivalent radius, outwardness the cosine between
    the pull and the direction from the garment's centroid to its start."""
    heuristic = HeuristicPolicy()
    h, w = scenes["mask"].shape[1:]
    per_scene = []
    for mask, rgb in zip(scenes["mask"], scenes["rgb"]):
        ys, xs = np.nonzero(mask)
        depth = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        per_scene.append((mask, ys.mean(), xs.mean(), np.sqrt(mask.sum() / np.pi), depth,
                          heuristic.act(None, mask).field.score, rgb.astype(np.float32).mean(-1)))
    rows = []
    for scene, (x0, y0, theta, d) in zip(samples["scene"], samples["action"]):
        mask, cy, cx, radius, depth, h_score, gray = per_scene[int(scene)]
        c, r, path_c, path_r = _pull_pixels(x0, y0, theta, d, w, h)
        vx, vy = x0 - cx, y0 - cy
        rows.append([np.hypot(vx, vy) / radius, (np.cos(theta) * vx + np.sin(theta) * vy) / max(np.hypot(vx, vy), 1e-6),
                     d / radius, depth[r, c] / radius, h_score[r, c], float(mask[path_r[-1], path_c[-1]]),
                     float(mask[path_r, path_c].mean()), gray[r, c] / 255.0])
    return np.asarray(rows, np.float64)


def _pull_pixels(x0: float, y0: float, theta: float, d: float, w: int, h: int
                 ) -> tuple[int, int, np.ndarray, np.ndarray]:
    """A pull's start pixel (column, row) and 12 pixels along its path, start to end, inside the image."""
    t = np.linspace(0.0, 1.0, 12)
    path_c = np.clip(np.round(x0 + t * d * np.cos(theta)).astype(int), 0, w - 1)
    path_r = np.clip(np.round(y0 + t * d * np.sin(theta)).astype(int), 0, h - 1)
    return int(np.clip(round(x0), 0, w - 1)), int(np.clip(round(y0), 0, h - 1)), path_c, path_r


def height_features(heights: np.ndarray, samples: dict[str, np.ndarray]) -> np.ndarray:
    """(N, len(HEIGHT_FEATURES)) in millimetres: under the start pixel (3x3 mean), the spread of heights within
    two pixels of it (folds and edges of layers), the highest point the tip's path crosses, and under the end."""
    h, w = heights.shape[1:]
    kernel = np.ones((5, 5), np.uint8)
    millimetres = heights * 1000.0
    local = [(cv2.blur(m, (3, 3)), cv2.dilate(m, kernel) - cv2.erode(m, kernel)) for m in millimetres]
    rows = []
    for scene, (x0, y0, theta, d) in zip(samples["scene"], samples["action"]):
        mm = millimetres[int(scene)]
        mean3, spread = local[int(scene)]
        c, r, path_c, path_r = _pull_pixels(x0, y0, theta, d, w, h)
        rows.append([mean3[r, c], spread[r, c], mm[path_r, path_c].max(), mm[path_r[-1], path_c[-1]]])
    return np.asarray(rows, np.float64)


def target_features(scenes: dict[str, np.ndarray], samples: dict[str, np.ndarray]) -> np.ndarray:
    """(N, len(TARGET_FEATURES)) for alignment: the cosine between the pull and the direction from its start to
    the target's centroid, whether it starts on cloth outside the target and ends inside it, and the distance
    from its start to the target in units of the garment's equivalent radius."""
    h, w = scenes["mask"].shape[1:]
    per_scene = []
    for mask, target in zip(scenes["mask"], scenes["target"]):
        ys, xs = np.nonzero(target)
        outside = cv2.distanceTransform((~target).astype(np.uint8), cv2.DIST_L2, 5)
        per_scene.append((mask & ~target, target, ys.mean(), xs.mean(), outside, np.sqrt(max(mask.sum(), 1) / np.pi)))
    rows = []
    for scene, (x0, y0, theta, d) in zip(samples["scene"], samples["action"]):
        cloth_outside, target, ty, tx, outside, radius = per_scene[int(scene)]
        c, r, path_c, path_r = _pull_pixels(x0, y0, theta, d, w, h)
        vx, vy = tx - x0, ty - y0
        rows.append([(np.cos(theta) * vx + np.sin(theta) * vy) / max(np.hypot(vx, vy), 1e-6),
                     float(cloth_outside[r, c]), float(target[path_r[-1], path_c[-1]]), outside[r, c] / radius])
    return np.asarray(rows, np.float64)


def picks(score: np.ndarray, gain: np.ndarray, state: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each state of ``rows`` (with two pulls or more) takes its top-scored pull: (whether it is within 0.01 of
    the state's best, the gain it picks), one entry a state in state order."""
    hits, picked = [], []
    for s in np.unique(state[rows]):
        idx = rows[state[rows] == s]
        if len(idx) < 2:
            continue
        best = idx[np.argmax(score[idx])]
        hits.append(gain[best] >= gain[idx].max() - 0.01)
        picked.append(gain[best])
    return np.asarray(hits, bool), np.asarray(picked, np.float64)


def pick_quality(score: np.ndarray, gain: np.ndarray, state: np.ndarray, rows: np.ndarray) -> tuple[float, float, int]:
    """(share within 0.01 of the best, mean gain picked, states) when each state of ``rows`` takes its top-scored pull."""
    hits, picked = picks(score, gain, state, rows)
    return float(np.mean(hits)), float(np.mean(picked)), len(hits)


def paired_line(name: str, a: np.ndarray, b: np.ndarray, gain: np.ndarray, state: np.ndarray, rows: np.ndarray) -> str:
    """The gain picked by ranker ``a`` minus that by ``b``, state by state: mean ± standard error."""
    diff = picks(a, gain, state, rows)[1] - picks(b, gain, state, rows)[1]
    se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else float("nan")
    return f"{name}: {diff.mean():+.4f} ± {se:.4f} a state ({len(diff)} states)"


def network_scores(checkpoint: Path, rgb: np.ndarray, samples: dict[str, np.ndarray]) -> np.ndarray:
    """Each pull's score: the checkpoint's score map of its state at its start pixel."""
    import torch

    from policies.checkpoint import load_checkpoint
    from policies.map_figure import predict_maps

    net, _ = load_checkpoint(checkpoint, kind="action_field")
    with torch.inference_mode():
        maps = np.concatenate([predict_maps(net, rgb[i : i + 32])["score"] for i in range(0, len(rgb), 32)])
    h, w = maps.shape[1:]
    cols = np.clip(np.round(samples["action"][:, 0]).astype(int), 0, w - 1)
    rows = np.clip(np.round(samples["action"][:, 1]).astype(int), 0, h - 1)
    return maps[samples["scene"], rows, cols]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path, action="append", default=[],
                        help="an action-field checkpoint whose score ranks too (repeat)")
    parser.add_argument("--val-fraction", type=float, default=0.3, help="share of seeds held out (training's draw)")
    parser.add_argument("--label", choices=("coverage_delta", "view_coverage_delta", "iou_delta"),
                        default="coverage_delta", help="the gain to rank by: the projected area's change, the "
                        "coverage the camera sees, or the IoU with the scene's target (alignment; adds the "
                        "pull's features relative to the target)")
    parser.add_argument("--steps", type=step_range, help="held-out states reached after LO-HI actions only, e.g. 15-35 "
                        "(the rankers still learn from every training state)")
    parser.add_argument("--rollout", choices=ROLLOUTS, help="held-out states of this rollout only (who took the "
                        "actions before them)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    store = DataStore.open(args.store)
    scenes, samples = store.read_scenes(), store.read_samples()
    X, gain, state = pull_features(scenes, samples), samples[args.label].astype(np.float64), samples["scene"]
    aligning = args.label == "iou_delta"
    if aligning:
        if "target" not in scenes:
            raise SystemExit(f"{args.store} keeps no target masks; --label iou_delta needs an alignment store")
        names = FEATURES + TARGET_FEATURES
        X = np.hstack([X, target_features(scenes, samples)])
    else:
        names = FEATURES
    if not np.isfinite(gain).all():
        raise SystemExit(f"{args.store} has no {args.label} label (a store made before Dec 18); use --label coverage_delta")
    held = held_out(scenes["seed"], args.val_fraction, 0)[state]  # rankers learn from the other seeds only
    val = held.copy()
    if args.steps:
        val &= (scenes["step"][state] >= args.steps[0]) & (scenes["step"][state] <= args.steps[1])
    if args.rollout:
        val &= scenes["rollout"][state] == ROLLOUTS.index(args.rollout)
    if not val.any():
        raise SystemExit(f"{args.store} has no held-out state with these --steps / --rollout; widen them")
    rankers = {name: X[:, k] for k, name in enumerate(names)}
    rankers["-depth"] = -X[:, FEATURES.index("depth")]
    if store.has_heights:
        H = height_features(scenes["height"], samples)
        rankers.update({name: H[:, k] for k, name in enumerate(HEIGHT_FEATURES)})
        rankers["-height_at_start"] = -H[:, 0]
    try:
        from sklearn.ensemble import HistGradientBoostingRegressor

        def boosted(features: np.ndarray) -> np.ndarray:
            model = HistGradientBoostingRegressor(max_iter=300, learning_rate=0.05, max_leaf_nodes=15,
                                                  min_samples_leaf=40, random_state=0)
            return model.fit(features[~held], gain[~held]).predict(features)

        rankers["boosting (all features)"] = boosted(X)
        if store.has_heights:
            rankers["boosting (all features and the heights)"] = boosted(np.hstack([X, H]))
    except ImportError:
        print("scikit-learn is not installed: the boosting row is left out (pip install scikit-learn)")
    for checkpoint in args.checkpoint:
        rankers[f"score of {checkpoint}"] = network_scores(checkpoint, scenes["rgb"], samples)
    rng = np.random.default_rng(0)
    rankers["random pick"] = rng.random(len(gain))
    field = samples["proposer"] == PROPOSERS.index("action_field")
    sets = (("all pulls", np.flatnonzero(val)), ("the action field's proposals", np.flatnonzero(val & field)))
    lines = [f"{args.store}: {len(np.unique(state[val]))} held-out states, {int(val.sum())} labelled pulls", "",
             "| ranker | " + " | ".join(f"{n}: within 0.01 / gain picked" for n, _ in sets) + " |",
             "| --- | " + " | ".join("---" for _ in sets) + " |"]
    for name, score in rankers.items():
        cells = [f"{w:.0%} / {g:+.4f}" for w, g, _ in (pick_quality(score, gain, state, rows) for _, rows in sets)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    best = [np.mean([gain[rows[state[rows] == s]].max() for s in np.unique(state[rows])]) for _, rows in sets]
    mean = [np.mean([gain[rows[state[rows] == s]].mean() for s in np.unique(state[rows])]) for _, rows in sets]
    lines.append("| the state's best (an oracle) | " + " | ".join(f"100% / {b:+.4f}" for b in best) + " |")
    lines.append("| the state's mean | " + " | ".join(f"— / {m:+.4f}" for m in mean) + " |")
    comparisons = [("boosting (all features and the heights)", "boosting (all features)"),
                   ("height_at_start", "outwardness"), ("height_at_start", "heuristic_score"),
                   ("boosting (all features)", "outwardness"), ("boosting (all features)", "toward_target")]
    comparisons = [(a, b) for a, b in comparisons if a in rankers and b in rankers]
    for set_name, rows in sets if comparisons else ():
        lines += ["", f"Paired, the gain one ranker picks minus another's (among {set_name}):", ""]
        lines += [f"- {paired_line(f'{a} against {b}', rankers[a], rankers[b], gain, state, rows)}"
                  for a, b in comparisons]
    if not aligning:  # lengths of outward pulls: a smoothing question
        lines += _outward_lengths(X, gain, samples)
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        command = " ".join([f"python bench/pull_predictability.py --store {args.store}"]
                           + [f"--checkpoint {c}" for c in args.checkpoint] + [f"--val-fraction {args.val_fraction:g}"]
                           + ([f"--label {args.label}"] if args.label != "coverage_delta" else [])
                           + ([f"--steps {args.steps[0]}-{args.steps[1]}"] if args.steps else [])
                           + ([f"--rollout {args.rollout}"] if args.rollout else []))
        args.out.write_text(f"$ {command}\n\n{text}\n")


def step_range(text: str) -> tuple[int, int]:
    lo, sep, hi = text.partition("-")
    if not (sep and lo.isdigit() and hi.isdigit() and int(lo) <= int(hi)):
        raise argparse.ArgumentTypeError(f"{text!r} is not LO-HI (two whole numbers, LO <= HI, e.g. 15-35)")
    return int(lo), int(hi)


def _outward_lengths(X: np.ndarray, gain: np.ndarray, samples: dict[str, np.ndarray]) -> list[str]:
    """The mean gain of the uniform pulls that point outward, by length; the proposers' median lengths."""
    lines = ["", "Uniform pulls of all states (their length drawn at random) that point outward (outwardness > 0.9), "
              "by length in garment radii:", "", "| length | pulls | mean gain ± s.e. |", "| --- | --- | --- |"]
    length = X[:, FEATURES.index("length")]
    outward = (samples["proposer"] == PROPOSERS.index("random")) & (X[:, FEATURES.index("outwardness")] > 0.9)
    for lo, hi in ((0.0, 0.6), (0.6, 0.9), (0.9, 1.2), (1.2, 1.6), (1.6, 5.0)):
        g = gain[outward & (length >= lo) & (length < hi)]
        if len(g) > 1:
            lines.append(f"| {lo:g}-{hi:g} | {len(g)} | {g.mean():+.4f} ± {g.std(ddof=1) / np.sqrt(len(g)):.4f} |")
    medians = {name: np.median(length[samples["proposer"] == PROPOSERS.index(name)]) for name in ("action_field", "heuristic")}
    lines.append("Median length of the action field's proposals {action_field:.2f}, of the heuristic's {heuristic:.2f} "
                 "radii.".format(**medians))
    return lines


if __name__ == "__main__":
    main()
