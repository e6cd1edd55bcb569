"""The oracle (best of K tried pulls) and the on-policy expert data it labels."""

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from calibration.table_mapping import TableMapper
from drivers.errors import ConfigError
from mock_hardware.drivers import MockArm, MockCamera
from policies.store import DIFFICULTY_CODES, PROPOSERS, ROLLOUTS, DataStore
from robot_app.cli import app
from robot_app.expert_data import ExpertDataConfig, generate_expert, seed_plan
from robot_app.oracle import OracleConfig, OracleRequest
from robot_app.sim_setup import make_sim_cell
from robot_app.trial_setup import SimTrialSetup, make_policy, runner_on_cell
from trials.record import read_record
from trials.runner import TrialConfig
from trials.stopping import StopRule

# No network in these tests: the heuristic's best and uniform pulls keep them short.
SMALL = OracleConfig(candidates=3, from_action_field=0, from_heuristic=1, seed=1)


def test_the_oracle_executes_the_best_pull_it_tried_and_that_pull_is_what_the_physics_gives():
    cell = make_sim_cell("tshirt", None, "hard", 4)
    camera = MockCamera(cell)
    mapper = TableMapper(camera.intrinsics, camera.T_base_camera)
    oracle, arm = OracleRequest(SMALL, checkpoint="/nonexistent.pt").bind(cell, mapper, 3.0, camera.ground_truth_mask)
    start, coverage_before = cell.snapshot(), cell.coverage()
    decision = oracle.act(camera.capture(), camera.ground_truth_mask(), k=3)
    gains = [o.gain for o in oracle.last_outcomes]
    assert len(gains) >= 2 and gains == sorted(gains, reverse=True) and decision.action.score == gains[0]
    # Every try was put back (to 1e-3: after a step MuJoCo's body positions lag its joint positions by one step).
    assert cell.coverage() == pytest.approx(coverage_before, abs=1e-3)
    # Each try keeps the mask its objective drew (the expert data's IoU label): the mask of the state it reached.
    now = cell.snapshot()
    for outcome in oracle.last_outcomes:
        cell.restore(outcome.after)
        redrawn = camera.ground_truth_mask()
        assert outcome.after_mask is not None and (outcome.after_mask != redrawn).mean() < 1e-3
    cell.restore(now)
    arm.pull(mapper.to_command(decision.action, 3.0))  # executed by restoring the tried outcome
    cached = cell.coverage()
    assert cached - coverage_before == pytest.approx(oracle.last_outcomes[0].coverage_delta, abs=1e-3)
    # The same pull run in the physics from the same state reaches the same coverage: deterministic.
    cell.restore(start)
    MockArm(cell).pull(mapper.to_command(decision.action, 3.0))
    assert cell.coverage() == pytest.approx(cached, abs=1e-3)


def test_the_expected_gain_oracle_ranks_by_its_nudged_copies_and_executes_the_pull_as_given():
    cell = make_sim_cell("tshirt", None, "hard", 4)
    camera = MockCamera(cell)
    mapper = TableMapper(camera.intrinsics, camera.T_base_camera)
    oracle, arm = OracleRequest(replace(SMALL, nudges=2), checkpoint="/nonexistent.pt", name="oracle_expected").bind(
        cell, mapper, 3.0, camera.ground_truth_mask)
    groups = []
    try_all = oracle.trier.try_all
    oracle.trier.try_all = lambda proposals: groups.append(try_all(proposals)) or groups[-1]
    coverage_before = cell.coverage()
    decision = oracle.act(camera.capture(), camera.ground_truth_mask(), k=3)
    assert oracle.name == "oracle_expected" and len(groups) == 3 and all(len(g) == 3 for g in groups)
    # Each candidate is valued by the mean gain of its two nudged copies, not by the gain it reached itself.
    value = {id(g[0]): np.mean([o.gain for o in g[1:]]) for g in groups}
    assert [a.score for a in decision.candidates] == pytest.approx([value[id(o)] for o in oracle.last_outcomes])
    assert [a.score for a in decision.candidates] == sorted((a.score for a in decision.candidates), reverse=True)
    assert any(a.score != o.gain for a, o in zip(decision.candidates, oracle.last_outcomes))
    # Executed as given: the state the best-valued candidate reached when it was tried.
    best = oracle.last_outcomes[0]
    assert (decision.action.x_px, decision.action.y_px) == (best.action.x_px, best.action.y_px)
    arm.pull(mapper.to_command(decision.action, 3.0))
    assert cell.coverage() - coverage_before == pytest.approx(best.coverage_delta, abs=1e-3)


def test_the_oracle_ranks_tries_by_the_coverage_in_the_cameras_view():
    # A trial is scored from the camera: cloth slid off the view's edge must not count for the oracle either.
    cell = make_sim_cell("tshirt", None, "flat", 3, 200)
    camera = MockCamera(cell)
    mapper = TableMapper(camera.intrinsics, camera.T_base_camera)
    oracle, _ = OracleRequest(SMALL, checkpoint="/nonexistent.pt").bind(cell, mapper, 3.0, camera.ground_truth_mask)
    in_view = oracle.trier.objective
    assert in_view() == pytest.approx(cell.coverage(), abs=0.03)  # flat, whole and centred: the two agree
    cell.place_garment(np.array([cell.camera.view_extent_m[0] / 2, 0.0]), 0.0)  # centre on the view's right edge
    assert cell.coverage() == pytest.approx(1.0, abs=0.03)
    assert 0.3 < in_view() < 0.7


def test_an_oracle_trial_gains_at_every_step_it_takes(tmp_path):
    cell = make_sim_cell("tshirt", None, "hard", 5)
    config = TrialConfig(stop=StopRule(max_actions=2, plateau_actions=0, target_value=None), rerun=False)
    policy = OracleRequest(SMALL, checkpoint="/nonexistent.pt")
    result = runner_on_cell(cell, SimTrialSetup(seed=5), policy, tmp_path / "t", config).run()
    assert result.actions == 2
    record = read_record(tmp_path / "t")
    assert record.start["policy"] == "oracle"
    truth = [s["coverage_truth"] for s in record.steps]
    # Best of three from each state: at least the uniform pull's best, and in practice a gain.
    assert truth[-1] > truth[0]


def test_the_oracle_is_refused_on_the_real_cell_before_anything_connects(tmp_path):
    for name in ("oracle", "oracle_expected"):
        with pytest.raises(ConfigError, match="simulated"):
            make_policy(name).act(None, np.ones((2, 2), bool))
    result = CliRunner().invoke(app, ["run-trial", "--policy", "oracle", "--cell", str(tmp_path / "cell.toml")])
    assert result.exit_code != 0
    assert "cannot be put back" in str(result.exception) + result.output
    with pytest.raises(ConfigError, match="--arm sim"):
        runner_on_cell(make_sim_cell("tshirt", None, "easy", 1), SimTrialSetup(arm="ur-sim"), OracleRequest(SMALL),
                       tmp_path / "u", TrialConfig(rerun=False))


def test_oracle_config_refuses_more_proposals_than_candidates():
    with pytest.raises(ConfigError, match="must fit"):
        OracleConfig(candidates=4, from_action_field=3, from_heuristic=2)
    with pytest.raises(ConfigError, match="nudges"):
        OracleConfig(nudges=-1)


def _seed_with(config: ExpertDataConfig, rollout: str, steps: int) -> int:
    return next(s for s in range(500) if (p := seed_plan(s, config)).rollout == rollout and p.steps == steps)


def test_an_expert_store_whose_oracle_kept_pulls_by_projected_area_resumes_only_so():
    from robot_app.datagen import check_same_generation
    from robot_app.expert_data import store_attrs

    old = store_attrs(ExpertDataConfig())
    del old["generation"]["rank_by"]  # stores made before Dec 18
    with pytest.raises(ConfigError, match="rank_by='projected', not 'in_view'"):
        check_same_generation(Path("old"), old, store_attrs(ExpertDataConfig()))
    check_same_generation(Path("old"), old, store_attrs(ExpertDataConfig(rank_by="projected")))
    with pytest.raises(ConfigError, match="rank_by"):
        ExpertDataConfig(rank_by="area")


@pytest.mark.slow
def test_expert_data_labels_every_oracle_state_and_resumes_without_repeating(tmp_path):
    config = ExpertDataConfig(candidates=replace(SMALL, from_action_field=1), oracle_fraction=0.5, hard_fraction=1.0)
    oracle_seed = _seed_with(config, "oracle", 1)
    network_seed = _seed_with(config, "action_field", 1)
    store = generate_expert(tmp_path / "s", [oracle_seed, network_seed], config)
    scenes, samples = store.read_scenes(), store.read_samples()
    by_seed = {int(s): i for i, s in enumerate(scenes["seed"])}
    # The oracle's rollout labels its start and the state it reached; the network's only its last state.
    assert sorted(scenes["seed"].tolist()) == sorted([oracle_seed, oracle_seed, network_seed])
    oracle_rows = np.flatnonzero(scenes["seed"] == oracle_seed)
    assert scenes["step"][oracle_rows].tolist() == [0, 1]
    assert scenes["rollout"][oracle_rows].tolist() == [ROLLOUTS.index("none"), ROLLOUTS.index("oracle")]
    assert scenes["step"][by_seed[network_seed]] == 1
    assert scenes["rollout"][by_seed[network_seed]] == ROLLOUTS.index("action_field")
    # The oracle's second state is where its first pull best by the camera's view led; each pull carries
    # both its in-view and its projected coverage change.
    first = np.flatnonzero(samples["scene"] == oracle_rows[0])
    best = first[np.argmax(samples["view_coverage_delta"][first])]
    assert scenes["coverage"][oracle_rows[1]] == pytest.approx(
        scenes["coverage"][oracle_rows[0]] + samples["coverage_delta"][best], abs=1e-3)
    assert np.isfinite(samples["view_coverage_delta"]).all()
    assert np.abs(samples["view_coverage_delta"] - samples["coverage_delta"]).max() < 0.2
    assert set(samples["proposer"].tolist()) <= set(range(len(PROPOSERS)))
    assert PROPOSERS.index("action_field") in samples["proposer"]
    # Pulls are stored in policy pixels, on the garment.
    for row in range(store.n_scenes):
        x, y = samples["action"][samples["scene"] == row, :2].T
        assert scenes["mask"][row][np.round(y).astype(int).clip(0, 95), np.round(x).astype(int).clip(0, 127)].mean() > 0.5
    n = store.n_samples
    again = generate_expert(tmp_path / "s", [oracle_seed, network_seed], config)
    assert again.n_samples == n  # nothing run twice
    with pytest.raises(ConfigError, match="resume it with the same options"):
        generate_expert(tmp_path / "s", [oracle_seed], replace(config, oracle_fraction=0.4))
    assert DataStore.open(tmp_path / "s").format_version == 2


def test_an_expert_store_can_keep_each_states_height_map_and_resumes_only_alike(tmp_path):
    config = ExpertDataConfig(candidates=SMALL, heights=True)
    seed = _seed_with(config, "action_field", 0)
    store = generate_expert(tmp_path / "s", [seed], config)
    scenes = store.read_scenes()
    height, mask = scenes["height"][0], scenes["mask"][0]
    assert height.shape == mask.shape == store.image_shape
    # The crumpled garment stands off the table, layers on layers; the bare table reads zero.
    assert np.median(height[mask]) > 0.005 and height[mask].max() > 0.02
    assert np.abs(height[~mask & ~cv2.dilate(mask.astype(np.uint8), np.ones((5, 5))).astype(bool)]).max() < 0.002
    with pytest.raises(ConfigError, match="keeps height maps; resume it with --heights"):
        generate_expert(tmp_path / "s", [seed + 1], replace(config, heights=False))
    generate_expert(tmp_path / "plain", [seed], replace(config, heights=False))
    with pytest.raises(ConfigError, match="has no height maps; resume it without --heights"):
        generate_expert(tmp_path / "plain", [seed + 1], config)


def test_a_store_made_before_the_cell_named_its_friction_cone_resumes_on_todays_cell():
    from robot_app.datagen import check_same_generation
    from robot_app.expert_data import store_attrs

    today = store_attrs(ExpertDataConfig())
    old = store_attrs(ExpertDataConfig())
    del old["physics"]["friction_cone"], old["physics"]["impratio"]  # stores made before Dec 18
    check_same_generation(Path("old"), old, today)
    elliptic = store_attrs(ExpertDataConfig())
    elliptic["physics"]["friction_cone"] = "elliptic"
    with pytest.raises(ConfigError, match="friction_cone='elliptic', not 'pyramidal'"):
        check_same_generation(Path("other"), elliptic, today)


def test_an_expert_store_made_before_the_oracle_could_nudge_resumes_and_a_nudging_one_does_not_mix():
    from robot_app.datagen import check_same_generation
    from robot_app.expert_data import store_attrs

    today = store_attrs(ExpertDataConfig())
    old = store_attrs(ExpertDataConfig())
    del old["generation"]["candidates"]["nudges"]  # stores made before the expected-gain oracle
    check_same_generation(Path("old"), old, today)
    nudging = store_attrs(ExpertDataConfig(candidates=replace(ExpertDataConfig().candidates, nudges=3)))
    with pytest.raises(ConfigError, match=r"generation\.candidates\.nudges=0, not 3"):
        check_same_generation(Path("old"), old, nudging)
    old["generation"]["candidates"]["candidates"] = 8
    with pytest.raises(ConfigError, match=r"generation\.candidates\.candidates=8, not 12"):
        check_same_generation(Path("old"), old, today)


def test_alignment_expert_seeds_roll_out_as_an_alignment_trial_decides_and_may_start_flat():
    config = ExpertDataConfig(task="align", hard_fraction=0.3, flat_fraction=0.35)
    plans = [seed_plan(s, config) for s in range(300)]
    assert max(p.steps for p in plans) == 35  # an alignment trial decides at steps 0-35
    assert {p.difficulty for p in plans} == {"hard", "easy", "flat"}
    # A smoothing seed's plan is what it was when the shipped store was made (a resumed store depends on it).
    store = DataStore.open(Path(__file__).parents[1] / "data" / "long_sleeve_expert")
    made = store.attrs["generation"]
    smoothing = ExpertDataConfig(hard_fraction=made["hard_fraction"], oracle_fraction=made["oracle_fraction"])
    scenes = store.read_scenes()
    for row in np.flatnonzero(scenes["rollout"] == ROLLOUTS.index("action_field"))[:40]:
        plan = seed_plan(int(scenes["seed"][row]), smoothing)
        assert (plan.rollout, plan.steps, plan.difficulty) == \
            ("action_field", int(scenes["step"][row]), DIFFICULTY_CODES[int(scenes["difficulty"][row])])
    with pytest.raises(ConfigError, match="more than all"):
        ExpertDataConfig(hard_fraction=0.7, flat_fraction=0.4)
    with pytest.raises(ConfigError, match="task"):
        ExpertDataConfig(task="fold")
    with pytest.raises(ConfigError, match="IoU"):
        ExpertDataConfig(task="align", rank_by="projected")


@pytest.mark.slow
def test_alignment_expert_data_follows_the_best_iou_pull_and_labels_coverage_too(tmp_path):
    from policies.inference import file_digest
    from policies.registry import task_checkpoint

    config = ExpertDataConfig(task="align", candidates=replace(SMALL, from_action_field=1), oracle_fraction=0.5,
                              hard_fraction=0.0, flat_fraction=1.0)
    oracle_seed = _seed_with(config, "oracle", 1)
    store = generate_expert(tmp_path / "align", [oracle_seed], config)
    scenes, samples = store.read_scenes(), store.read_samples()
    generation = store.attrs["generation"]
    assert generation["task"] == "align"
    assert generation["checkpoint_sha256"] == file_digest(task_checkpoint("action_field", "align"))
    assert scenes["step"].tolist() == [0, 1]
    assert scenes["difficulty"].tolist() == [DIFFICULTY_CODES.index("flat")] * 2
    # The oracle kept the pull that gained the most IoU with the target: the next state's IoU is the first
    # state's plus (about: the store measures at the policy's resolution, the oracle at the camera's) the best.
    first = samples["scene"] == 0
    assert scenes["iou"][1] - scenes["iou"][0] == pytest.approx(samples["iou_delta"][first].max(), abs=0.02)
    assert (scenes["target"][0] == scenes["target"][1]).all() and scenes["target"][0].any()
    # Every pull also carries its in-view coverage change, measured on the mask it reached, not its IoU change.
    assert np.isfinite(samples["view_coverage_delta"]).all()
    assert np.abs(samples["view_coverage_delta"] - samples["coverage_delta"]).max() < 0.2
    assert PROPOSERS.index("action_field") in samples["proposer"]
    with pytest.raises(ConfigError, match="task='align', not 'smooth'"):
        generate_expert(tmp_path / "align", [oracle_seed], replace(config, task="smooth"))
