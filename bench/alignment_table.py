"""One alignment table from several evaluation folders: the baselines' and each λs model's (same scenes).

    python bench/alignment_table.py --out results/tables/alignment \
        results/evaluations/align:heuristic results/evaluations/align:random "results/evaluations/align_ablation/ls0:action_field=action field, λs = 0 (shipped)" \
        "results/evaluations/align_ablation/ls25:action_field=action field, λs = 25"

Each argument is FOLDER:POLICY[=LABEL]; the folders must be alignment evaluations of one simulated cell.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path


from robot_app.alignment_report import alignment_table, write_alignment_reports
from policies.store import recorded_physics_version
from robot_app.evaluation import EvalConfig, read_results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sources", nargs="+", help="FOLDER:POLICY[=LABEL]")
    parser.add_argument("--out", type=Path, required=True, help="results/tables/alignment (writes .md and _iou_vs_step.png)")
    args = parser.parse_args()
    rows, versions, tasks, max_actions = [], set(), set(), set()
    for source in args.sources:
        spec, _, label = source.partition("=")
        folder, _, policy = spec.rpartition(":")
        settings = json.loads((Path(folder) / "config.json").read_text())
        versions.add(recorded_physics_version(settings))
        tasks.add(settings.get("task", "smooth"))
        max_actions.add(settings["max_actions"])
        rows += [{**r, "policy": label or policy} for r in read_results(Path(folder)) if r["policy"] == policy]
    if len(versions) > 1 or tasks != {"align"} or len(max_actions) > 1:
        sys.exit("the folders must be alignment evaluations of one physics version and one action budget: "
                 f"{versions} {tasks} {max_actions}")
    config = EvalConfig(policies=(), categories=("long_sleeve",), task="align", max_actions=max_actions.pop())
    tmp = args.out.parent / (args.out.name + "_tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    write_alignment_reports(tmp, rows, config)
    args.out.with_suffix(".md").write_text((tmp / "results.md").read_text())
    shutil.move(tmp / "iou_vs_step.png", args.out.parent / f"{args.out.name}_iou_vs_step.png")
    shutil.rmtree(tmp)
    print((args.out.with_suffix(".md")).read_text())


if __name__ == "__main__":
    main()
