"""Alignment: target poses and masks, the heuristic, the stop rule, trials, evaluation, data and the shape loss."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.errors import ConfigError, PolicyError
from drivers.types import CameraIntrinsics, Frame
from mock_hardware.garments import catalogue_outline
from mock_hardware.scene import SimCameraConfig
from policies.align_heuristic import AlignHeuristicPolicy
from policies.targets import (TargetPose, check_pose_fits, iou, load_target_mask, paper_pose, target_mask,
                              target_pixels)
from trials.record import read_record
from trials.stopping import StopRule

ROOT = Path(__file__).resolve().parents[1]
CAMERA = SimCameraConfig()
INTR = CAMERA.intrinsics()
T = CAMERA.T_world_camera()


def cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robot_app.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin", "HOME": str(Path.home())})


def _frame(h: int = 480, w: int = 640) -> Frame:
    return Frame(np.zeros((h, w, 3), np.uint8), np.full((h, w), 1.25, np.float32), INTR, 0.0)


# --- targets ------------------------------------------------------------------------------------------
def test_paper_pose_is_centred_under_the_camera_with_the_neck_to_the_right():
    outline = catalogue_outline("tshirt", seed=4)
    pose = paper_pose(INTR, T)
    assert abs(pose.x_m) < 1e-9 and abs(pose.y_m) < 1e-9 and pose.yaw_deg == 0.0
    ys, xs = np.nonzero(target_mask(outline, INTR, T))
    assert abs(ys.mean() - INTR.cy) < 15 and abs(xs.mean() - INTR.cx) < 40
    # The garment's +y end (neck and shoulders) is the image's rightmost part.
    pts = target_pixels(outline, INTR, T)
    assert pts[np.argmax(outline.polygon_m[:, 1]), 0] >= pts[:, 0].max() - 1


def test_a_pose_turned_by_90_degrees_is_the_paper_mask_turned_by_90_degrees():
    outline = catalogue_outline("long_sleeve", seed=1)
    base = target_mask(outline, INTR, T, TargetPose(0.0, 0.0, 0.0))
    turned = target_mask(outline, INTR, T, TargetPose(0.0, 0.0, 90.0))
    # Table +90 degrees (counter-clockwise seen from above) is clockwise in an image whose y points down.
    M = cv2.getRotationMatrix2D((INTR.cx, INTR.cy), 90.0, 1.0)
    expected = cv2.warpAffine(base.astype(np.uint8), M, (INTR.width, INTR.height), flags=cv2.INTER_NEAREST) > 0
    assert iou(turned, expected) > 0.95
    shifted = target_mask(outline, INTR, T, TargetPose(0.1, 0.0, 0.0))
    dx = 0.1 * INTR.fx / CAMERA.height_m
    assert abs(np.nonzero(shifted)[1].mean() - np.nonzero(base)[1].mean() - dx) < 2


def test_target_pose_parsing_and_fit():
    assert TargetPose.parse("0.05, -0.1, 30") == TargetPose(0.05, -0.1, 30.0)
    for bad in ("1,2", "a,b,c", "0,0,nan", ""):
        with pytest.raises(ConfigError, match="X,Y,YAW_DEG"):
            TargetPose.parse(bad)
    outline = catalogue_outline("long_sleeve", seed=1)
    check_pose_fits(outline, INTR, T, TargetPose(0.0, 0.0, 90.0))  # sleeves along the view's long side
    with pytest.raises(ConfigError, match="14% of the garment's outline"):
        check_pose_fits(outline, INTR, T, TargetPose(0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="outside the camera's view"):
        check_pose_fits(outline, INTR, T, TargetPose(0.5, 0.0, 0.0))


def test_target_mask_files_are_checked(tmp_path):
    good = np.zeros((480, 640), np.uint8)
    good[100:300, 200:400] = 255
    cv2.imwrite(str(tmp_path / "good.png"), good)
    mask = load_target_mask(tmp_path / "good.png", 640, 480, flat_area_px=good.astype(bool).sum())
    assert mask.dtype == bool and mask.sum() == 200 * 200
    cv2.imwrite(str(tmp_path / "small.png"), good[:240, :320])
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((480, 640), np.uint8))
    grey = good.copy()
    grey[0, 0] = 128
    cv2.imwrite(str(tmp_path / "grey.png"), grey)
    colour = np.zeros((480, 640, 3), np.uint8)
    colour[..., 2] = good
    cv2.imwrite(str(tmp_path / "colour.png"), colour)
    (tmp_path / "junk.png").write_bytes(b"not a png")
    cases = {"small.png": "camera's size", "empty.png": "empty", "grey.png": "not binary",
             "colour.png": "colour image", "junk.png": "could not be read", "missing.png": "does not exist"}
    for name, message in cases.items():
        with pytest.raises(ConfigError, match=message):
            load_target_mask(tmp_path / name, 640, 480)
    with pytest.raises(ConfigError, match="flat area"):
        load_target_mask(tmp_path / "good.png", 640, 480, flat_area_px=4 * 200 * 200)


# --- the heuristic ------------------------------------------------------------------------------------
def test_heuristic_pulls_what_sticks_out_into_the_bare_target():
    target = np.zeros((480, 640), bool)
    target[150:330, 220:420] = True
    garment = np.zeros_like(target)
    garment[150:330, 330:530] = True  # shifted 110 px right: its right part sticks out
    policy = AlignHeuristicPolicy()
    with pytest.raises(PolicyError, match="no target"):
        policy.act(_frame(), garment)
    policy.set_target(target)
    decision = policy.act(_frame(), garment, k=5)
    a = decision.action
    assert not target[int(a.y_px), int(a.x_px)] and garment[int(a.y_px), int(a.x_px)]
    assert np.cos(a.theta_rad) < -0.9  # towards the left, where the target is bare
    # The bare part (x < 330) lies ~190 px from the far edge: the longest pull the heuristic makes.
    assert a.distance_px == pytest.approx(policy.max_distance_px)
    inside = np.zeros_like(target)
    inside[200:280, 260:380] = True  # wholly inside: fill the farthest hole
    decision = policy.act(_frame(), inside, k=3)
    assert inside[int(decision.action.y_px), int(decision.action.x_px)]
    assert decision.action.distance_px > 20


def test_alignment_stop_rule_watches_iou():
    rule = StopRule.for_alignment()
    assert rule.max_actions == 36 and rule.metric == "IoU"
    assert rule.reason([0.2, 0.96], 1) == "target IoU 0.95 reached"
    flat = [0.2] + [0.5] * 11
    assert "no IoU gain" in rule.reason(flat, 11)
    assert rule.reason([0.2 + 0.02 * i for i in range(12)], 11) is None


# --- trials -------------------------------------------------------------------------------------------
def test_alignment_trial_records_iou_every_step_and_replay_shows_it(tmp_path):
    out = tmp_path / "align"
    run = cli("run-trial", "--task", "align", "--garment", "tshirt", "--difficulty", "flat", "--seed", "2",
              "--policy", "heuristic", "--max-actions", "2", "--out", str(out))
    assert run.returncode == 0, run.stderr
    assert "IoU with the target" in run.stdout
    record = read_record(out)
    assert record.start["task"] == "align" and record.start["target"]["paper_pose"] is True
    assert [s["step"] for s in record.steps] == [0, 1, 2]
    assert all(0.0 <= s["iou"] <= 1.0 for s in record.steps)
    assert record.end["ious"] == [s["iou"] for s in record.steps]
    summary = cli("replay", str(out), "--summary")
    assert summary.returncode == 0 and "IoU" in summary.stdout and "task align" in summary.stdout


def test_alignment_arguments_are_refused_before_anything_moves(tmp_path):
    far = cli("run-trial", "--task", "align", "--garment", "tshirt", "--target-pose", "0.6,0,0",
              "--out", str(tmp_path / "a"))
    assert far.returncode != 0 and "outside the camera's view" in far.stderr
    assert not (tmp_path / "a" / "trial.jsonl").exists()
    smooth = cli("run-trial", "--target-pose", "0,0,0", "--out", str(tmp_path / "b"))
    assert smooth.returncode != 0 and "--task align" in smooth.stderr
    learned = cli("run-trial", "--task", "align", "--policy", "action_field", "--target-pose", "0.05,0,20",
                  "--checkpoint", str(ROOT / "policies/checkpoints/action_field.pt"), "--out", str(tmp_path / "c"))
    assert learned.returncode != 0 and "paper's target pose only" in learned.stderr
    cv2.imwrite(str(tmp_path / "small.png"), np.full((10, 10), 255, np.uint8))
    mask = cli("run-trial", "--task", "align", "--target-mask", str(tmp_path / "small.png"), "--out", str(tmp_path / "d"))
    assert mask.returncode != 0 and "camera's size" in mask.stderr


def test_alignment_oracle_executes_its_best_iou_gain():
    from calibration.table_mapping import TableMapper
    from mock_hardware.drivers import MockCamera
    from robot_app.oracle import OracleConfig, OracleRequest
    from robot_app.sim_setup import make_sim_cell

    cell = make_sim_cell("tshirt", None, "flat", 5, 200)
    camera = MockCamera(cell)
    camera.connect()
    target = target_mask(cell.outline, camera.intrinsics, camera.T_base_camera)
    config = OracleConfig(candidates=4, from_action_field=0, from_heuristic=2)
    oracle, arm = OracleRequest(config, checkpoint="/nonexistent.pt").bind(
        cell, TableMapper(camera.intrinsics, camera.T_base_camera), 3.0, task="align", true_mask=camera.ground_truth_mask)
    oracle.set_target(target)
    before = iou(camera.ground_truth_mask(), target)
    decision = oracle.act(camera.capture(), camera.ground_truth_mask(), k=4)
    gains = [o.gain for o in oracle.last_outcomes]
    assert gains == sorted(gains, reverse=True) and decision.action.score == gains[0]
    arm.pull(oracle.last_outcomes[0].command)
    # Restoring a tried state re-renders it to within a pixel or two of the union.
    assert iou(camera.ground_truth_mask(), target) - before == pytest.approx(gains[0], abs=1e-3)


def test_alignment_evaluation_reports_iou_after_10_and_36(tmp_path):
    from robot_app.alignment_report import alignment_table, summarize_alignment
    from robot_app.evaluation import EvalConfig, evaluate

    config = EvalConfig(policies=("heuristic",), categories=("tshirt",), difficulties=("easy",), scenes=1,
                        max_actions=2, plateau_actions=0, workers=1, task="align", vertices=200)
    rows = evaluate(tmp_path / "ev", config)
    assert len(rows) == 1 and len(rows[0]["ious"]) == 3
    summary = summarize_alignment(rows, config)[0]
    assert summary.iou_late == pytest.approx(rows[0]["ious"][-1])
    # The paper measured long sleeves over 36 actions: its rows appear beside such a column only, not as rows of
    # dashes or beside a shorter run's IoU.
    assert "(paper)" not in alignment_table(summarize_alignment(rows, config), config)
    as_long_sleeve = [{**r, "category": "long_sleeve"} for r in rows]
    sleeve_config = EvalConfig(**{**config.__dict__, "categories": ("long_sleeve",)})
    assert "(paper)" not in alignment_table(summarize_alignment(as_long_sleeve, sleeve_config), sleeve_config)
    sleeve_36 = EvalConfig(**{**sleeve_config.__dict__, "max_actions": 36})
    assert "| λs = 25 (paper) | 0.560 / 0.621 |" in alignment_table(summarize_alignment(as_long_sleeve, sleeve_36),
                                                                     sleeve_36)
    with pytest.raises(ConfigError, match="task"):
        evaluate(tmp_path / "ev", EvalConfig(**{**config.__dict__, "task": "smooth"}))


# --- data and training --------------------------------------------------------------------------------
def test_alignment_data_keeps_targets_and_masks_after_pulls(tmp_path):
    from policies.store import DIFFICULTY_CODES, DataStore
    from robot_app.datagen import GenerationConfig, generate, scene_plan, scene_targets

    config = GenerationConfig(hard_fraction=0.0, flat_fraction=1.0, target_fraction=0.5, pulls_per_scene=3,
                              vertices=120, after_masks=True)
    assert scene_plan(7, config)[1] == "flat"
    store = generate(tmp_path / "s", [7], config)
    scenes, samples = store.read_scenes(), store.read_samples()
    assert scenes["difficulty"][0] == DIFFICULTY_CODES.index("flat")
    target = scenes["target"][0]
    assert target.any() and scenes["iou"][0] == pytest.approx(iou(scenes["mask"][0], target), abs=1e-6)
    # Stores made before they kept targets get the same masks again from the seeds.
    assert np.array_equal(scene_targets(scenes["seed"], scenes["category"], (96, 128))[0], target)
    after = store.read_after_masks()
    assert after.shape == (len(samples["iou_delta"]), 96, 128)
    relabelled = [iou(m, target) - scenes["iou"][0] for m in after]
    assert np.allclose(relabelled, samples["iou_delta"], atol=1e-6)
    with pytest.raises(ConfigError, match="new --out"):
        generate(tmp_path / "plain", [8], GenerationConfig(pulls_per_scene=1, vertices=120))  # makes a store
        generate(tmp_path / "plain", [9], config)


def _tiny_alignment_store(path, with_targets=True):
    """Six 128x96 scenes of a rectangle beside its target, each with four labelled pulls."""
    from policies.store import DataStore, SceneRecord

    rng = np.random.default_rng(0)
    s = DataStore.create_or_open(path, 96, 128, {"generation": {}, "physics_version": 9})
    if not with_targets:
        del s.group["scenes/target"]
    for seed in range(6):
        mask = np.zeros((96, 128), bool)
        mask[30:60, 40 + seed : 80 + seed] = True
        target = np.zeros_like(mask)
        target[30:60, 44:84] = True
        n = 4
        s.append_scene(SceneRecord(rng.integers(0, 255, (96, 128, 3), dtype=np.uint8), mask, seed, 0, 2, 0.9, 0.8,
                                   {"action": np.column_stack([np.full(n, 50.0), np.full(n, 45.0), rng.uniform(-3, 3, n),
                                                               np.full(n, 10.0)]),
                                    "coverage_delta": np.full(n, 0.01), "iou_delta": rng.uniform(0.0, 0.05, n),
                                    "slid_m": np.full(n, 0.1), "contact": np.ones(n, bool)},
                                   target=target))
    return path


def test_shape_loss_trains_on_store_targets_and_needs_them(tmp_path):
    from policies.losses import LossWeights
    from policies.train import train
    from policies.train_config import TrainConfig

    store = _tiny_alignment_store
    config = TrainConfig(epochs=1, batch_size=4, threads=1, label="iou_delta", loss=LossWeights(lambda_s=25.0),
                         val_fraction=0.3)
    last = train(store(tmp_path / "with", True), tmp_path / "run", config, progress=lambda _: None)
    from policies.checkpoint import load_checkpoint

    history = load_checkpoint(last)[1]["extra"]["history"]
    assert history[0]["train_L_shape"] > 0
    with pytest.raises(ConfigError, match="target mask"):
        train(store(tmp_path / "without", False), tmp_path / "run2", config, progress=lambda _: None)


def test_the_shape_loss_ablation_trains_evaluates_and_tabulates_each_weight(tmp_path):
    store = _tiny_alignment_store(tmp_path / "store")
    out = tmp_path / "table"
    run = cli("ablation", "shape-loss", "--data", str(store), "--lambdas", "0,25", "--epochs", "1", "--scenes", "1",
              "--max-actions", "1", "--workers", "1", "--runs", str(tmp_path / "runs"), "--evals", str(tmp_path / "ev"),
              "--out", str(out))
    assert run.returncode == 0, run.stderr
    table = out.with_suffix(".md").read_text()
    assert "| 0 |" in table and "| 25 |" in table and out.with_suffix(".png").exists()
    for tag in ("ls0", "ls25"):
        rows = [json.loads(line) for line in (tmp_path / "ev" / tag / "results.jsonl").read_text().splitlines()]
        assert len(rows) == 1 and len(rows[0]["ious"]) == 2
        assert (tmp_path / "ev" / tag / "results.md").exists()
    bad = cli("ablation", "shape-loss", "--data", str(store), "--lambdas", "-1")
    assert bad.returncode != 0 and "non-negative" in bad.stderr


def test_learned_alignment_policies_take_the_one_image_pass():
    from policies.registry import make_policy

    # A left-right mirror changes the target pose: mirror-averaging would mix two targets' fields.
    policy = make_policy("action_field", checkpoint=ROOT / "policies/checkpoints/action_field.pt", task="align")
    assert policy.name == "action_field" and policy.mirror_average is False and hasattr(policy, "set_target")
    assert make_policy("action_field", checkpoint=ROOT / "policies/checkpoints/action_field.pt").mirror_average
    with pytest.raises(ConfigError, match="no alignment checkpoint"):
        make_policy("spatial_action_map", checkpoint=ROOT / "policies/checkpoints/no_such_align.pt", task="align")


def test_the_spatial_action_map_trains_on_the_iou_change_and_aligns_with_the_shipped_baseline(tmp_path):
    from policies.checkpoint import load_checkpoint
    from policies.registry import make_policy, task_checkpoint
    from policies.train import train
    from policies.train_config import TrainConfig

    config = TrainConfig(model="spatial_action_map", epochs=1, batch_size=4, threads=1, label="iou_delta",
                         rotations=False, group_by_scene=False, val_fraction=0.3)
    assert config.alignment  # the IoU label keeps only the mirror that keeps the target
    last = train(_tiny_alignment_store(tmp_path / "store"), tmp_path / "run", config, progress=lambda _: None)
    net, payload = load_checkpoint(last)
    assert payload["extra"]["history"][0]["train_L_a"] > 0
    assert payload["extra"]["train_config"]["label"] == "iou_delta"
    shipped = task_checkpoint("spatial_action_map", "align")
    assert shipped.name == "spatial_action_map_align.pt" and shipped.exists()
    policy = make_policy("spatial_action_map", task="align", backend="torch")
    assert policy.name == "spatial_action_map" and hasattr(policy, "set_target")
    mask = np.zeros((480, 640), bool)
    mask[200:300, 250:400] = True
    decision = policy.act(_frame(), mask)
    assert mask[int(decision.action.y_px), int(decision.action.x_px)]


def test_the_ablation_reuses_a_whole_evaluation_whose_model_is_gone_and_only_that(tmp_path):
    import json

    from dataclasses import asdict

    from robot_app.ablation_cli import finished_rows
    from robot_app.evaluation import EvalConfig

    config = EvalConfig(policies=("action_field",), categories=("long_sleeve",), scenes=2, max_actions=36,
                        plateau_actions=10, task="align")
    folder = tmp_path / "ls0"
    folder.mkdir()
    settings = asdict(config)  # what an evaluation writes to its folder's config.json
    (folder / "config.json").write_text(json.dumps(settings))
    row = {"policy": "action_field", "category": "long_sleeve", "difficulty": "hard", "ious": [0.1, 0.2]}
    (folder / "results.jsonl").write_text(json.dumps({**row, "seed": config.first_seed}) + "\n")
    assert finished_rows(folder, config) is None  # one of two scenes: not whole
    with (folder / "results.jsonl").open("a") as fh:
        fh.write(json.dumps({**row, "seed": config.first_seed + 1}) + "\n")
    assert len(finished_rows(folder, config)) == 2
    (folder / "config.json").write_text(json.dumps({**settings, "max_actions": 10}))
    assert finished_rows(folder, config) is None  # made with another action budget
    assert finished_rows(tmp_path / "missing", config) is None
