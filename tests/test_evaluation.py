"""robot-app eval: same scenes for every policy, resumable, paper-style reports."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from drivers.errors import ConfigError, JobInterrupted
from mock_hardware.physics import PHYSICS_VERSION
from robot_app.evaluation import RESULTS_NAME, EvalConfig, evaluate, read_results
from robot_app.eval_summary import coverage_at, summarize, write_reports


def test_policies_share_each_scene_and_a_rerun_resumes(tmp_path):
    # A coarse mesh: what is tested is the bookkeeping, not the physics.
    config = EvalConfig(policies=("heuristic", "random"), categories=("towel",), difficulties=("easy",), scenes=1,
                        max_actions=2, plateau_actions=0, workers=1, vertices=200)
    rows = evaluate(tmp_path, config)
    assert sorted(r["policy"] for r in rows) == ["heuristic", "random"]
    # Both started from the same crumpled state.
    assert rows[0]["coverages"][0] == pytest.approx(rows[1]["coverages"][0], abs=1e-9)
    assert all(len(r["coverages"]) == 3 and len(r["decision_ms"]) == 2 for r in rows)

    # A run killed while writing its last line: that trial runs again, the other is kept.
    path = tmp_path / RESULTS_NAME
    lines = path.read_text().splitlines()
    path.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])
    again = evaluate(tmp_path, config)
    done = [r for r in again if "coverages" in r]
    assert sorted(r["policy"] for r in done) == ["heuristic", "random"]
    assert json.loads(lines[0]) in done  # the finished trial was not rerun

    written = write_reports(tmp_path, done, config)
    table = (tmp_path / "results.md").read_text()
    assert "| heuristic |" in table and "towel easy: 3 actions / final" in table
    assert all(p.exists() and p.stat().st_size > 0 for p in written)


def test_training_seeds_are_refused_for_evaluation():
    with pytest.raises(ConfigError, match="evaluation seeds start at"):
        EvalConfig(first_seed=10).scene_jobs()


def test_summary_carries_the_last_coverage_of_a_trial_that_stopped_early():
    assert coverage_at([0.3, 0.5], 3) == 0.5
    rows = [
        {"policy": "p", "category": "tshirt", "difficulty": "hard", "seed": 1, "coverages": [0.2, 0.4, 0.6, 0.8], "decision_ms": [10.0] * 3},
        {"policy": "p", "category": "tshirt", "difficulty": "hard", "seed": 2, "coverages": [0.4, 0.6], "decision_ms": [20.0]},
    ]
    config = EvalConfig(policies=("p",), categories=("tshirt",), max_actions=3)
    (s,) = summarize(rows, config)
    assert s.after_3 == pytest.approx(0.7) and s.final == pytest.approx(0.7) and s.initial == pytest.approx(0.3)
    assert s.decision_ms == pytest.approx(12.5)
    assert s.curve == pytest.approx([0.3, 0.5, 0.6, 0.7])


def test_an_unreadable_results_line_is_skipped(tmp_path):
    (tmp_path / RESULTS_NAME).write_text('{"policy": "a"}\n{"poli')
    assert read_results(tmp_path) == [{"policy": "a"}]


def test_a_folder_resumes_only_with_its_own_settings_and_weights(tmp_path):
    from robot_app.evaluation import check_resumable

    config = EvalConfig(policies=("action_field", "heuristic"), max_actions=10)
    (tmp_path / RESULTS_NAME).write_text(json.dumps(
        {"policy": "action_field", "category": "tshirt", "difficulty": "hard", "seed": 1, "coverages": [0.4, 0.5]}) + "\n")
    (tmp_path / "config.json").write_text(json.dumps({"max_actions": 10, "repeat_radius_px": 32.0, "physics_version": PHYSICS_VERSION,
                                                      "weights": {"action_field": "aaaa"}}))
    check_resumable(tmp_path, config, {"action_field": "aaaa"})  # the same weights: fine
    with pytest.raises(ConfigError, match="other weights"):
        check_resumable(tmp_path, config, {"action_field": "bbbb"})
    with pytest.raises(ConfigError, match="max_actions=10, not 5"):
        check_resumable(tmp_path, EvalConfig(policies=("heuristic",), max_actions=5), {})
    # New weights for a policy with no results yet are fine.
    check_resumable(tmp_path, config, {"spatial_action_map": "cccc"})
    # A folder from before the repeat rule ran without it: resuming it with the rule on is refused.
    (tmp_path / "config.json").write_text(json.dumps({"max_actions": 10, "physics_version": PHYSICS_VERSION, "weights": {"action_field": "aaaa"}}))
    with pytest.raises(ConfigError, match="repeat_radius_px=0.0, not 32.0"):
        check_resumable(tmp_path, config, {"action_field": "aaaa"})
    check_resumable(tmp_path, replace(config, repeat_radius_px=0.0), {"action_field": "aaaa"})
    # A folder that names its physics by the older key resumes; one of other physics does not.
    legacy = {"max_actions": 10, "repeat_radius_px": 32.0, "weights": {"action_field": "aaaa"}}
    (tmp_path / "config.json").write_text(json.dumps({**legacy, "cell_version": PHYSICS_VERSION}))
    check_resumable(tmp_path, config, {"action_field": "aaaa"})
    (tmp_path / "config.json").write_text(json.dumps({**legacy, "cell_version": PHYSICS_VERSION - 1}))
    with pytest.raises(ConfigError, match=f"physics_version={PHYSICS_VERSION - 1}, not {PHYSICS_VERSION}"):
        check_resumable(tmp_path, config, {"action_field": "aaaa"})
    # A folder made with the first physics, which recorded no version, is not topped up with trials of this one.
    (tmp_path / "config.json").write_text(json.dumps(legacy))
    with pytest.raises(ConfigError, match=f"physics_version=1, not {PHYSICS_VERSION}"):
        check_resumable(tmp_path, config, {"action_field": "aaaa"})


def test_a_folder_of_todays_cell_is_not_topped_up_with_trials_of_other_physics(tmp_path):
    from robot_app.evaluation import check_resumable

    (tmp_path / RESULTS_NAME).write_text(json.dumps(
        {"policy": "heuristic", "category": "tshirt", "difficulty": "hard", "seed": 1, "coverages": [0.4, 0.5]}) + "\n")
    # Written before the key existed: today's cell.
    (tmp_path / "config.json").write_text(json.dumps({"max_actions": 10, "repeat_radius_px": 32.0,
                                                      "physics_version": PHYSICS_VERSION, "weights": {}}))
    check_resumable(tmp_path, EvalConfig(policies=("heuristic",)), {})
    other = EvalConfig(policies=("heuristic",), physics_changes="friction_cone=elliptic impratio=10")
    assert (other.physics().friction_cone, other.physics().impratio) == ("elliptic", 10)
    with pytest.raises(ConfigError, match="physics_changes='', not 'friction_cone=elliptic impratio=10'"):
        check_resumable(tmp_path, other, {})
    with pytest.raises(ConfigError, match="--physics: physics change 'tip_fricton=2'"):
        EvalConfig(physics_changes="tip_fricton=2")
    # Nor with trials of a camera whose depth errs.
    with pytest.raises(ConfigError, match="depth_noise_mm=0.0, not 2.0"):
        check_resumable(tmp_path, EvalConfig(policies=("heuristic",), depth_noise_mm=2.0), {})
    with pytest.raises(ConfigError, match="--depth-noise-mm must be 0-20"):
        EvalConfig(depth_noise_mm=-1)


def test_replace_sets_aside_the_results_of_other_weights_and_keeps_the_rest(tmp_path):
    from robot_app.evaluation import check_resumable, set_aside, stale_policies, trial_folder

    rows = [{"policy": p, "category": "tshirt", "difficulty": "hard", "seed": s, "coverages": [0.4, 0.5]}
            for p in ("action_field", "heuristic") for s in (1, 2)]
    (tmp_path / RESULTS_NAME).write_text("".join(json.dumps(r) + "\n" for r in rows))
    for r in rows:
        trial_folder(tmp_path, r).mkdir(parents=True)
        (trial_folder(tmp_path, r) / "trial.jsonl").write_text("{}\n")
    (tmp_path / "config.json").write_text(json.dumps({"max_actions": 10, "repeat_radius_px": 32.0, "physics_version": PHYSICS_VERSION,
                                                      "weights": {"action_field": "aaaa"}}))
    assert stale_policies(tmp_path, {"action_field": "aaaa"}) == {}
    assert stale_policies(tmp_path, {"action_field": "bbbb", "spatial_action_map": "cccc"}) == {"action_field": "aaaa"}

    assert set_aside(tmp_path, "action_field", "action_field_aaaa") == 2
    assert [r["policy"] for r in read_results(tmp_path)] == ["heuristic", "heuristic"]
    aside = tmp_path / "replaced" / "action_field_aaaa"
    assert read_results(aside) == rows[:2]  # nothing recorded is lost
    assert sorted(p.name for p in (aside / "trials").iterdir()) == ["tshirt_hard_1_action_field", "tshirt_hard_2_action_field"]
    assert not trial_folder(tmp_path, rows[0]).exists() and trial_folder(tmp_path, rows[2]).exists()
    check_resumable(tmp_path, EvalConfig(policies=("action_field", "heuristic")), {"action_field": "bbbb"})
    # The old rows stay an evaluation of their own: settings and weights they were made with.
    kept = json.loads((aside / "config.json").read_text())
    assert kept["weights"] == {"action_field": "aaaa"} and kept["policies"] == ["action_field"]
    assert kept["physics_version"] == PHYSICS_VERSION and kept["max_actions"] == 10


def test_eval_writes_the_weights_it_used(tmp_path):
    config = EvalConfig(policies=("heuristic",), categories=("towel",), difficulties=("easy",), scenes=1,
                        max_actions=1, plateau_actions=0, workers=1, vertices=200)
    evaluate(tmp_path, config)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["max_actions"] == 1 and saved["weights"] == {}
    with pytest.raises(ConfigError, match="max_actions=1, not 2"):
        evaluate(tmp_path, replace(config, max_actions=2))


def test_paper_tables_put_each_cell_where_the_paper_has_it():
    from robot_app.eval_summary import paper_tables

    rows = []
    for seed, cov in ((1, 0.6), (2, 0.8)):
        rows.append({"policy": "heuristic", "category": "towel", "difficulty": "easy", "seed": seed,
                     "coverages": [0.5, cov], "decision_ms": [4.0]})
        rows.append({"policy": "heuristic", "category": "skirt", "difficulty": "hard", "seed": seed,
                     "coverages": [0.4, cov - 0.1], "decision_ms": [6.0]})
    config = EvalConfig(policies=("heuristic",), categories=("towel", "skirt"), difficulties=("hard", "easy"), max_actions=1)
    text = paper_tables(summarize(rows, config), config)
    table_1, table_2 = text.split("Table II")
    row_1 = next(line for line in table_1.splitlines() if line.startswith("| heuristic"))
    # long_sleeve hard, long_sleeve easy, towel hard: not run; towel easy: mean 0.7 of 2 scenes.
    assert row_1.split(" | ")[1:5] == ["—", "—", "—", "0.700 ± 0.100 (n=2)"]
    row_2 = next(line for line in table_2.splitlines() if line.startswith("| heuristic"))
    assert row_2.split(" | ")[2] == "0.600 ± 0.100 (n=2)"  # skirt is the second column
    assert "| action field (paper) | 0.854 | 0.989 | 0.944 | — | 22.6 |" in table_1


def test_the_reports_cover_every_task_and_policy_the_folder_holds(tmp_path):
    """Table I and Table II are grown by several runs into one folder; each report shows all of it."""
    rows = [
        {"policy": "heuristic", "category": "towel", "difficulty": "easy", "seed": 1, "coverages": [0.5, 0.7], "decision_ms": [4.0]},
        {"policy": "random", "category": "skirt", "difficulty": "hard", "seed": 1, "coverages": [0.4, 0.45], "decision_ms": [1.0]},
    ]
    # The last run named only random on skirts.
    config = EvalConfig(policies=("random",), categories=("skirt",), difficulties=("hard",), max_actions=1)
    summaries = summarize(rows, config)
    assert [(s.policy, s.category, s.difficulty) for s in summaries] == [
        ("random", "skirt", "hard"), ("heuristic", "towel", "easy")]  # the named one first
    write_reports(tmp_path, rows, config)
    table = (tmp_path / "results.md").read_text()
    assert "skirt hard: 3 actions / final" in table and "towel easy: 3 actions / final" in table
    heuristic_row = next(line for line in table.splitlines() if line.startswith("| heuristic"))
    assert heuristic_row.split(" | ")[1:3] == ["—", "0.700 ± 0.000 / 0.700 ± 0.000"]
    tables = (tmp_path / "paper_tables.md").read_text()
    assert "| heuristic | — | — | — | 0.700 ± 0.000 (n=1) | 4.0 |" in tables


def test_paired_differences_pair_scenes_by_seed_across_folders():
    from robot_app.eval_summary import paired_final_coverage

    a = [{"policy": "x", "category": "tshirt", "difficulty": "hard", "seed": s, "coverages": [0.4, 0.5 + 0.01 * s]}
         for s in range(4)]
    b = [{"policy": "y", "category": "tshirt", "difficulty": "hard", "seed": s, "coverages": [0.4, 0.45]}
         for s in range(1, 6)] + [{"policy": "y", "category": "tshirt", "difficulty": "hard", "seed": 0, "error": "x"}]
    (row,) = paired_final_coverage(a, "x", b, "y")
    assert row.n == 3  # seeds 1-3: those both finished
    assert row.difference == pytest.approx(np.mean([0.05 + 0.01 * s for s in (1, 2, 3)]))
    assert row.se == pytest.approx(np.std([0.06, 0.07, 0.08], ddof=1) / np.sqrt(3))


def test_one_process_evaluating_two_checkpoints_in_turn_runs_each_with_its_own_weights():
    from policies.registry import CHECKPOINTS
    from robot_app.evaluation import _policy

    shipped = EvalConfig(policies=("action_field_single",))
    other = replace(shipped, checkpoint=str(CHECKPOINTS / "action_field_align.pt"))
    first, second = _policy("action_field_single", 0, shipped), _policy("action_field_single", 0, other)
    assert first is not second
    assert _policy("action_field_single", 1, shipped) is first  # the next scene reuses the loaded one
    a, b = (next(iter(p.net.state_dict().values())) for p in (first, second))
    assert not torch.equal(a, b)


def test_the_oracles_draw_from_each_scenes_own_stream_whatever_a_worker_ran_before():
    from robot_app.evaluation import _policy

    config = EvalConfig(policies=("oracle", "oracle_expected"), task="align")
    for name in config.policies:
        _policy(name, 1_000_000, config)  # the scene a worker happened to run first
        assert _policy(name, 1_000_002, config).config.seed == 1_000_002


def test_an_evaluation_stopped_midway_leaves_the_tables_of_the_scenes_it_finished(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import robot_app.evaluation as evaluation
    from robot_app.cli import app

    ran = evaluation._worker
    calls = []

    def stopped_after_one(job):
        calls.append(job)
        if len(calls) > 1:
            raise KeyboardInterrupt  # the user stops the run during its second scene
        return ran(job)

    monkeypatch.setattr(evaluation, "_worker", stopped_after_one)
    with pytest.raises(JobInterrupted) as stopped:  # robot_app.cli.main turns it into "stopped by ..." and exit 130
        CliRunner().invoke(app, ["eval", "--policies", "heuristic", "--categories", "towel", "--difficulties",
                                 "easy", "--scenes", "2", "--max-actions", "1", "--plateau-actions", "0",
                                 "--workers", "1", "--out", str(tmp_path)])
    assert stopped.value.exit_code == 130 and "the same command resumes" in str(stopped.value)
    assert len(calls) == 2
    table = (tmp_path / "results.md").read_text()
    assert "towel easy" in table and "heuristic" in table
    assert [s["n"] for s in json.loads((tmp_path / "results.json").read_text())] == [1]


def test_a_finished_trial_whose_row_was_lost_is_taken_from_its_record_not_run_again(tmp_path, monkeypatch):
    import robot_app.evaluation as evaluation
    from trials.record import RECORD_NAME

    config = EvalConfig(policies=("heuristic",), categories=("towel",), difficulties=("easy",), scenes=1,
                        max_actions=2, plateau_actions=0, workers=1, vertices=200)
    (row,) = evaluate(tmp_path, config)
    (tmp_path / RESULTS_NAME).write_text("")  # the row lost (the file replaced under the running evaluation)
    record = evaluation.trial_folder(tmp_path, row) / RECORD_NAME
    whole = record.read_text()

    def must_not_run(job):
        raise AssertionError(f"ran {job[0]} again")

    monkeypatch.setattr(evaluation, "_worker", must_not_run)
    assert evaluate(tmp_path, config) == [row]
    assert read_results(tmp_path) == [row]

    # A trial that a fault ended, or one of another scene, is no finished row: it runs again.
    for broken in (whole.replace(f'"stop_reason": "{row["stop_reason"]}"', '"stop_reason": "force limit: 41 N"'),
                   whole.replace(f'"seed": {row["seed"]}', f'"seed": {row["seed"] + 1}', 1)):
        assert broken != whole
        (tmp_path / RESULTS_NAME).write_text("")
        record.write_text(broken)
        with pytest.raises(AssertionError, match="ran"):
            evaluate(tmp_path, config)


def test_a_trial_recorded_before_its_policys_weights_were_written_is_not_read_back(tmp_path):
    import os

    from robot_app.evaluation import _row_from_record

    weights = tmp_path / "model.pt"
    weights.write_bytes(b"weights")
    config = EvalConfig(policies=("action_field",), categories=("towel",), checkpoint=str(weights))
    row = {"policy": "action_field", "category": "towel", "difficulty": "hard", "seed": 1_000_000}
    folder = tmp_path / "trial"
    folder.mkdir()
    lines = [{"kind": "start", "policy": "action_field", "category": "towel", "difficulty": "hard", "seed": 1_000_000,
              "task": "smooth"},
             {"kind": "step", "step": 0, "coverage": 0.5, "timings_ms": {"capture": 1.0}},
             {"kind": "step", "step": 1, "coverage": 0.6, "timings_ms": {"policy": 20.0}},
             {"kind": "end", "stop_reason": "10 actions made", "actions": 1, "coverages": [0.5, 0.6], "time": 1000.0}]
    (folder / "trial.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    os.utime(weights, (900.0, 900.0))  # the weights before the trial: its row is read back
    assert _row_from_record(row, folder, config) == {**row, "coverages": [0.5, 0.6], "actions": 1,
                                                     "stop_reason": "10 actions made", "decision_ms": [20.0]}
    os.utime(weights, (1100.0, 1100.0))  # retrained since: another model's trial
    assert _row_from_record(row, folder, config) is None


def test_an_outline_file_is_a_category_of_its_own_and_a_changed_file_is_refused(tmp_path, monkeypatch):
    import robot_app.evaluation as evaluation
    from robot_app.evaluation import outline_categories

    outline = tmp_path / "apron.json"
    outline.write_text(json.dumps({"name": "apron", "polygon_m": [[0, 0], [0.4, 0], [0.35, 0.45], [0.05, 0.45]]}))
    files, digests = outline_categories([outline])
    assert files == {"apron": str(outline)} and len(digests["apron"]) == 16
    out = tmp_path / "eval"
    config = EvalConfig(policies=("heuristic",), categories=("apron",), garment_files=files, garment_digests=digests,
                        difficulties=("easy",), scenes=1, max_actions=1, plateau_actions=0, workers=1, vertices=200)
    (row,) = evaluate(out, config)
    assert row["category"] == "apron" and len(row["coverages"]) == 2
    # Its area, not a catalogue garment's, is what coverage divides by: the flat outline covers about all of it.
    assert 0.2 < row["coverages"][-1] <= 1.05

    # The row lost: read back from the trial's record (which names the outline's category "custom").
    (out / RESULTS_NAME).write_text("")
    with monkeypatch.context() as patch:
        patch.setattr(evaluation, "_worker", lambda job: pytest.fail(f"ran {job[0]} again"))
        assert evaluate(out, config) == [row]

    outline.write_text(json.dumps({"polygon_m": [[0, 0], [0.5, 0], [0.5, 0.3], [0, 0.3]]}))
    changed = replace(config, garment_digests=outline_categories([outline])[1])
    with pytest.raises(ConfigError, match="another outline named 'apron'"):
        evaluate(out, changed)
    # A run of catalogue scenes in between keeps the outline's digest: the changed file is still refused after it.
    evaluate(out, replace(config, categories=("towel",), garment_files={}, garment_digests={}))
    assert json.loads((out / "config.json").read_text())["garment_digests"] == digests
    with pytest.raises(ConfigError, match="another outline named 'apron'"):
        evaluate(out, changed)

    catalogue_name = tmp_path / "towel.json"
    catalogue_name.write_text(outline.read_text())
    with pytest.raises(ConfigError, match="named like the catalogue"):
        outline_categories([catalogue_name])
    with pytest.raises(ConfigError, match="share the name"):
        outline_categories([outline, tmp_path / "eval" / ".." / "apron.json"])
    with pytest.raises(Exception, match="does not exist"):
        outline_categories([tmp_path / "missing.json"])


def test_paired_differences_over_several_tasks_end_with_all_of_their_scenes_pooled():
    from robot_app.eval_summary import paired_final_coverage

    def rows(policy, category, finals):
        return [{"policy": policy, "category": category, "difficulty": "hard", "seed": s, "coverages": [0.3, f]}
                for s, f in enumerate(finals)]

    a = rows("x", "tshirt", [0.6, 0.7]) + rows("x", "towel", [0.8, 0.9, 1.0])
    b = rows("y", "tshirt", [0.5, 0.5]) + rows("y", "towel", [0.8, 0.8, 0.8])
    towel, tshirt, pooled = paired_final_coverage(a, "x", b, "y")  # tasks in name order, then all
    assert (towel.category, tshirt.category, pooled.category) == ("towel", "tshirt", "all")
    assert tshirt.difference == pytest.approx(0.15) and towel.difference == pytest.approx(0.1)
    diffs = [0.1, 0.2, 0.0, 0.1, 0.2]
    assert pooled.n == 5 and pooled.difference == pytest.approx(np.mean(diffs))
    assert pooled.se == pytest.approx(np.std(diffs, ddof=1) / np.sqrt(5))
    assert len(paired_final_coverage(a[:2], "x", b[:2], "y")) == 1  # one task: no pooled row


def test_eval_runs_only_the_outline_files_it_is_given_unless_categories_are_named(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import robot_app.evaluation as evaluation
    from robot_app.cli import app

    outline = tmp_path / "apron.json"
    outline.write_text(json.dumps({"polygon_m": [[0, 0], [0.4, 0], [0.35, 0.45], [0.05, 0.45]]}))
    ran: list[str] = []

    def fake_scene(job):  # the wiring is tested here; the physics of an outline scene in the test above
        (category, difficulty, seed), config, todo, _ = job
        ran.append(category)
        assert config.garment_files.get(category, str(outline)) == str(outline)
        return [{"policy": p, "category": category, "difficulty": difficulty, "seed": seed, "coverages": [0.5, 0.6],
                 "actions": 1, "stop_reason": "max actions", "decision_ms": [1.0]} for p in todo]

    monkeypatch.setattr(evaluation, "_worker", fake_scene)
    common = ["eval", "--policies", "heuristic", "--scenes", "1", "--workers", "1", "--garment-file", str(outline)]
    result = CliRunner().invoke(app, common + ["--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert ran == ["apron"] and "apron hard" in (tmp_path / "a" / "results.md").read_text()
    ran.clear()
    result = CliRunner().invoke(app, common + ["--categories", "towel", "--out", str(tmp_path / "b")])
    assert result.exit_code == 0, result.output
    assert ran == ["towel", "apron"]


def test_a_trial_that_fails_unexpectedly_is_reported_the_rest_run_and_the_same_command_retries_it(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import robot_app.trial_setup as trial_setup
    from robot_app.cli import app
    from robot_app.seed_failures import RunIncomplete

    make_runner = trial_setup.runner_on_cell
    faulty = {1_000_000}

    def runner_with_a_fault(cell, setup, *args, **kwargs):
        runner = make_runner(cell, setup, *args, **kwargs)
        if setup.seed in faulty:
            def crash():
                raise FloatingPointError("a solver blow-up on this scene")
            runner.run = crash
        return runner

    monkeypatch.setattr(trial_setup, "runner_on_cell", runner_with_a_fault)
    command = ["eval", "--policies", "heuristic", "--categories", "towel", "--difficulties", "easy", "--scenes", "2",
               "--max-actions", "1", "--plateau-actions", "0", "--workers", "1", "--out", str(tmp_path)]
    result = CliRunner().invoke(app, command)
    assert isinstance(result.exception, RunIncomplete)
    assert "towel easy 1000000 (heuristic)" in str(result.exception)
    (cell,) = json.loads((tmp_path / "results.json").read_text())
    assert (cell["n"], cell["errors"]) == (1, 1)  # the other scene ran and is in the tables
    assert "FloatingPointError" in next(r for r in read_results(tmp_path) if "error" in r)["traceback"]

    faulty.clear()  # the cause mended: the same command runs only the failed trial
    result = CliRunner().invoke(app, command)
    assert result.exit_code == 0, result.output
    (cell,) = json.loads((tmp_path / "results.json").read_text())
    assert (cell["n"], cell["errors"]) == (2, 0)
    assert sum("coverages" in r for r in read_results(tmp_path)) == 2


def test_compare_judges_several_runs_of_a_recipe_by_each_scenes_mean_over_them(tmp_path):
    import json

    from typer.testing import CliRunner

    from robot_app.cli import app

    def folder(name: str, policy: str, finals: dict[int, float], physics: int = 3) -> str:
        path = tmp_path / name
        path.mkdir()
        (path / "config.json").write_text(json.dumps({"physics_version": physics, "task": "smooth"}))
        (path / "results.jsonl").write_text("".join(
            json.dumps({"policy": policy, "category": "tshirt", "difficulty": "hard", "seed": s,
                        "coverages": [0.4, f]}) + "\n" for s, f in finals.items()))
        return f"{path}:{policy}"

    run0 = folder("run0", "action_field", {0: 0.6, 1: 0.8, 2: 0.7})
    run1 = folder("run1", "action_field", {0: 0.8, 1: 0.6})  # seed 2 unfinished: only scenes both runs ended count
    base = folder("base", "heuristic", {0: 0.5, 1: 0.6, 2: 0.9})
    result = CliRunner().invoke(app, ["compare", f"{run0},{run1}", base])
    assert result.exit_code == 0, result.output
    # Per scene the runs' mean (0.7, 0.7) against the heuristic's (0.5, 0.6): differences 0.2 and 0.1.
    assert "| tshirt hard | 2 | 0.700 | 0.550 | +0.150 ± 0.050 |" in result.output

    other_cell = folder("old", "action_field", {0: 0.6}, physics=2)
    refused = CliRunner().invoke(app, ["compare", f"{run0},{other_cell}", base])
    assert refused.exit_code != 0
    assert "different physics" in str(refused.exception)
