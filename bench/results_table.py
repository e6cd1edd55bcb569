"""One results table from several evaluation folders, each policy's rows taken from the folder named for it.

    python bench/results_table.py --out results/tables/smoothing \
        results/evaluations/smoothing:action_field results/evaluations/smoothing:heuristic \
        results/evaluations/oracle:oracle

    python bench/results_table.py --out results/tables/alignment \
        results/evaluations/align:heuristic "results/evaluations/align_ablation/ls0:action_field=action field, λs = 0"

Each argument is FOLDER:POLICY[=LABEL]. The folders must hold one task (smoothing or alignment), one physics
version, one action budget and one set of physics changes. Smoothing writes OUT_paper_tables.md (Tables I and II)
and OUT_coverage_vs_step.png; alignment writes OUT.md and OUT_iou_vs_step.png.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

from policies.store import recorded_physics_version
from robot_app.alignment_report import write_alignment_reports
from robot_app.eval_summary import write_reports
from robot_app.evaluation import EvalConfig, read_results


def gather(sources: list[str]) -> tuple[list[dict], dict]:
    """The named policies' rows, relabelled, and the one setting of each kind their folders share."""
    rows, seen = [], {"physics version": set(), "task": set(), "action budget": set(), "physics changes": set(), "targets": set()}
    for source in sources:
        spec, _, label = source.partition("=")
        folder, _, policy = spec.rpartition(":")
        config_path = Path(folder) / "config.json"
        if not folder or not config_path.exists():
            sys.exit(f"{source}: expected FOLDER:POLICY[=LABEL] with an evaluation folder (one holding config.json)")
        settings = json.loads(config_path.read_text())
        seen["physics version"].add(recorded_physics_version(settings))
        seen["task"].add(settings.get("task", "smooth"))
        seen["action budget"].add(settings["max_actions"])
        seen["physics changes"].add(settings.get("physics_changes", ""))
        seen["targets"].add(settings.get("targets", "paper"))
        mine = [{**r, "policy": label or policy} for r in read_results(Path(folder)) if r["policy"] == policy]
        if not mine:
            sys.exit(f"{source}: {folder} holds no rows of policy {policy!r}")
        rows += mine
    mixed = {k: v for k, v in seen.items() if len(v) > 1}
    if mixed:
        sys.exit(f"the folders must agree on every setting that changes an outcome; they differ in {mixed}")
    return rows, {k: v.pop() for k, v in seen.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sources", nargs="+", help="FOLDER:POLICY[=LABEL]")
    parser.add_argument("--out", type=Path, required=True, help="results/tables/smoothing or results/tables/alignment")
    args = parser.parse_args()
    rows, shared = gather(args.sources)
    task = shared["task"]
    config = EvalConfig(policies=(), categories=("long_sleeve",), task=task, max_actions=shared["action budget"],
                        physics_changes=shared["physics changes"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=args.out.parent) as tmp:
        # What the folder's report writer names each file -> its name here.
        if task == "align":
            write_alignment_reports(Path(tmp), rows, config)
            kept = {"results.md": f"{args.out.name}.md", "iou_vs_step.png": f"{args.out.name}_iou_vs_step.png"}
        else:
            write_reports(Path(tmp), rows, config)
            kept = {"paper_tables.md": f"{args.out.name}_paper_tables.md",
                    "coverage_vs_step.png": f"{args.out.name}_coverage_vs_step.png"}
        for name, target in kept.items():
            shutil.move(Path(tmp) / name, args.out.parent / target)
    table = next(iter(kept.values()))
    print((args.out.parent / table).read_text())


if __name__ == "__main__":
    main()
