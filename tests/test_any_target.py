"""Alignment to any target: the target as the network's input, random reachable targets, training labels
computed from the masks after each pull, the policy, the CLI's choice of model and random-target evaluation."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from drivers.errors import ConfigError, PolicyError
from drivers.types import Frame
from mock_hardware.garments import catalogue_outline
from mock_hardware.scene import SimCameraConfig
from policies.targets import fits_view, iou, random_fitting_pose, target_pixels

ROOT = Path(__file__).resolve().parents[1]
CAMERA = SimCameraConfig()
INTR = CAMERA.intrinsics()
T = CAMERA.T_world_camera()
SHIPPED_ALIGN = ROOT / "policies/checkpoints/action_field_align.pt"


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robot_app.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          env={"MUJOCO_GL": "egl", "PATH": "/usr/bin:/bin", "HOME": str(Path.home())})


def test_a_network_given_a_target_channel_starts_as_the_network_it_was_made_from():
    from policies.network import ActionFieldNet, NetworkConfig, with_target_input

    torch.manual_seed(0)
    plain = ActionFieldNet(NetworkConfig(width=64, height=48)).eval()
    conditioned = with_target_input(plain).eval()
    assert conditioned.config.target_input and conditioned.config.in_channels == 4
    assert conditioned.encoder.conv1.weight.shape[1] == 4
    rgb = torch.randint(0, 256, (2, 3, 48, 64)).float()
    target = torch.randint(0, 2, (2, 1, 48, 64)).float() * 255
    with torch.no_grad():
        a, b = plain(rgb), conditioned(torch.cat([rgb, target], 1))
    for key in a:
        assert torch.allclose(a[key], b[key], atol=1e-5)
    # Once its target weights move, the target changes what it says.
    with torch.no_grad():
        conditioned.encoder.conv1.weight[:, 3].normal_()
        c = conditioned(torch.cat([rgb, 255 - target], 1))
    assert not torch.allclose(b["score"], c["score"])


def test_random_target_poses_fit_in_view_and_follow_their_seed():
    outline = catalogue_outline("long_sleeve", seed=3)
    poses = [random_fitting_pose(outline, INTR, T, np.random.default_rng([3, v])) for v in range(12)]
    for pose in poses:
        assert fits_view(target_pixels(outline, INTR, T, pose), INTR.width, INTR.height).all()
    assert len({round(p.yaw_deg, 3) for p in poses}) == 12  # turned at random, not the paper's pose
    assert random_fitting_pose(outline, INTR, T, np.random.default_rng([3, 0])) == poses[0]
    # An outline that fits nowhere keeps the paper's pose (centred, neck to +x).
    class Huge:
        polygon_m = outline.polygon_m * 5.0

    pose = random_fitting_pose(Huge(), INTR, T, np.random.default_rng(0), tries=5)
    assert pose.yaw_deg == 0.0


def _store_with_after_masks(path):
    """Four scenes of a rectangle; each pull's after-mask is the rectangle moved by its pull."""
    from policies.store import DataStore, SceneRecord

    rng = np.random.default_rng(0)
    store = DataStore.create_or_open(path, 96, 128, {"generation": {}, "physics_version": 9}, after_masks=True)
    for seed in range(4):
        mask = np.zeros((96, 128), bool)
        mask[30:60, 40:80] = True
        target = np.zeros_like(mask)
        target[30:60, 44:84] = True
        shifts = rng.integers(-12, 13, size=(4, 2))
        after = np.stack([np.roll(mask, tuple(s), axis=(0, 1)) for s in shifts])
        n = len(shifts)
        store.append_scene(SceneRecord(
            rng.integers(0, 255, (96, 128, 3), dtype=np.uint8), mask, 100 + seed, 1, 2, 0.9, iou(mask, target),
            {"action": np.column_stack([np.full(n, 60.0), np.full(n, 45.0), rng.uniform(-3, 3, n), np.full(n, 10.0)]),
             "coverage_delta": np.full(n, 0.01),
             "iou_delta": np.array([iou(a, target) - iou(mask, target) for a in after], np.float32),
             "slid_m": np.full(n, 0.1), "contact": np.ones(n, bool)},
            target=target, after_masks=after))
    return DataStore.open(path)


def _bank(seeds, categories, shape, variants):
    """The store's own target first, then rectangles further right."""
    out = np.zeros((len(seeds), variants, *shape), bool)
    for v in range(variants):
        out[:, v, 30:60, 44 + 6 * v : 84 + 6 * v] = True
    return out


def _config(**kw):
    from policies.train_config import PruneConfig, TrainConfig

    # Nothing pruned, so that every (pull, target) row can be checked.
    return TrainConfig(label="iou_delta", conditioned=True, target_variants=3, val_fraction=0.25, threads=1,
                       prune=PruneConfig(drop_negative=False, keep_low_fraction=1.0), **kw)


def test_each_pull_is_labelled_towards_each_target_from_the_masks_the_store_kept(tmp_path):
    from policies.training_data import TrainingData

    store = _store_with_after_masks(tmp_path / "s")
    data = TrainingData(store, _config(), target_bank=_bank)
    samples, scenes, after = store.read_samples(), store.read_scenes(), store.read_after_masks()
    assert np.bincount(data.variant).tolist() == [len(after)] * 3
    bank = _bank(scenes["seed"], scenes["category"], (96, 128), 3)
    for row in range(len(data.label)):
        v, scene = data.variant[row], data.scene[row]
        sample = np.flatnonzero((samples["scene"] == scene) & np.all(samples["action"] == data.action[row], axis=1))[0]
        expected = iou(after[sample], bank[scene, v]) - iou(scenes["mask"][scene], bank[scene, v])
        assert data.label[row] == pytest.approx(expected, abs=1e-6)
    assert np.allclose(data.label[data.variant == 0], samples["iou_delta"], atol=1e-6)
    with pytest.raises(ConfigError, match="--conditioned"):
        TrainingData(store, _config())


def test_the_flattening_part_of_a_label_is_the_same_towards_every_target(tmp_path):
    from policies.training_data import TrainingData

    store = _store_with_after_masks(tmp_path / "s")
    plain = TrainingData(store, _config(), target_bank=_bank)
    both = TrainingData(store, _config(coverage_weight=0.5), target_bank=_bank)
    assert np.array_equal(plain.variant, both.variant) and np.array_equal(plain.action, both.action)
    # Every pull of the store flattened by 0.01: each (pull, target) row gains half of that.
    assert both.label - plain.label == pytest.approx(np.full(len(plain.label), 0.005), abs=1e-6)


def test_the_target_turns_and_mirrors_with_the_scene_as_the_fourth_input_channel(tmp_path):
    from policies.training_data import TrainingData

    data = TrainingData(_store_with_after_masks(tmp_path / "s"), _config(), target_bank=_bank)
    groups = data.groups(np.arange(len(data.label)))
    assert len(groups) == 4 * 3  # one image per (scene, target)
    plain = data.scene_batch(groups, None, 10.0)
    assert plain["rgb"].shape[1] == 4
    for j, g in enumerate(groups):
        expected = data.bank[data.scene[g[0]], data.variant[g[0]]]
        assert np.array_equal(plain["rgb"][j, 3].numpy() > 127, expected)
    turned = data.scene_batch(groups, np.random.default_rng(1), 10.0, rotations=True)
    moved = 0
    for j in range(len(groups)):
        channel = turned["rgb"][j, 3].numpy() > 127
        mask = turned["mask"][turned["image"] == j][0].numpy()
        assert np.array_equal(channel, turned["target"][turned["image"] == j][0].numpy())
        # The garment and its target move together: their overlap, and so the IoU labels, stay.
        before = plain["mask"][plain["image"] == j][0].numpy()
        assert iou(mask, channel) == pytest.approx(iou(before, plain["rgb"][j, 3].numpy() > 127), abs=0.05)
        moved += not np.array_equal(mask, before)
    assert moved >= len(groups) // 2


def test_a_conditioned_model_trains_from_a_fixed_target_one_and_aligns_to_the_target_it_is_given(tmp_path):
    from policies.action_field import ActionFieldPolicy
    from policies.checkpoint import load_checkpoint, takes_target
    from policies.train import train

    store = _store_with_after_masks(tmp_path / "s")
    last = train(store.path, tmp_path / "run", _config(epochs=1, batch_size=4), init_from=SHIPPED_ALIGN,
                 progress=lambda _: None, target_bank=_bank)
    assert takes_target(last) and not takes_target(SHIPPED_ALIGN)
    net, payload = load_checkpoint(last)
    row = payload["extra"]["history"][0]
    assert row["train_total"] > 0
    # The held-out scene's pulls ranked towards each of its two random targets too.
    assert row["val_rank_states"] == 1 and row["val_rank_random_states"] == 2
    assert 0.0 <= row["val_rank_random_within_001"] <= 1.0
    policy = ActionFieldPolicy(net, mirror_average=True)
    frame = Frame(np.full((480, 640, 3), 90, np.uint8), np.full((480, 640), 1.25, np.float32), INTR, 0.0)
    mask = np.zeros((480, 640), bool)
    mask[150:300, 200:400] = True
    with pytest.raises(PolicyError, match="--task align"):
        policy.act(frame, mask)
    target = np.zeros_like(mask)
    target[150:300, 260:460] = True
    policy.set_target(target)
    x = policy.network_input(frame.rgb)
    assert x.shape == (1, 4, 96, 128) and set(np.unique(x[0, 3])) == {0, 255}
    assert np.array_equal(x[0, 3] > 0, policy.spec.resize_mask(target))
    assert mask[int(round(policy.act(frame, mask).action.y_px)), int(round(policy.act(frame, mask).action.x_px))]


def test_a_conditioned_model_is_refused_for_smoothing_and_a_fixed_one_for_a_users_pose(tmp_path):
    from policies.checkpoint import save_checkpoint
    from policies.network import with_target_input
    from policies.checkpoint import load_checkpoint
    from policies.registry import make_policy
    from robot_app.trial_cli import any_target_policy

    conditioned = tmp_path / "any.pt"
    save_checkpoint(conditioned, with_target_input(load_checkpoint(SHIPPED_ALIGN)[0]))
    with pytest.raises(ConfigError, match="--task align"):
        make_policy("action_field", checkpoint=conditioned)
    aligned = make_policy("action_field", checkpoint=conditioned, task="align")
    assert aligned.conditioned and aligned.mirror_average  # the target mirrors with the image
    single = make_policy("action_field_single", checkpoint=conditioned, task="align")
    assert single.conditioned and not single.mirror_average and single.name == "action_field_single"
    assert any_target_policy("auto", conditioned) == ("action_field", conditioned)
    assert any_target_policy("heuristic", None) == ("heuristic", None)
    with pytest.raises(ConfigError, match="paper's target pose only"):
        any_target_policy("action_field", SHIPPED_ALIGN)


def test_random_target_evaluation_draws_a_fitting_pose_per_scene_and_needs_a_conditioned_model(tmp_path):
    from robot_app.evaluation import EvalConfig, evaluate, scene_target_pose
    from robot_app.sim_setup import make_sim_cell

    cell = make_sim_cell("tshirt", None, "flat", 1_000_000, 120)
    pose = scene_target_pose(cell, 1_000_000)
    assert pose == scene_target_pose(cell, 1_000_000) and pose != scene_target_pose(cell, 1_000_001)
    assert fits_view(target_pixels(cell.outline, INTR, T, pose), INTR.width, INTR.height).all()
    with pytest.raises(ConfigError, match="targets"):
        EvalConfig(targets="somewhere")
    config = EvalConfig(policies=("heuristic",), categories=("tshirt",), difficulties=("easy",), scenes=1,
                        max_actions=1, plateau_actions=0, workers=1, task="align", vertices=120, targets="random")
    rows = evaluate(tmp_path / "ev", config)
    assert len(rows) == 1 and len(rows[0]["ious"]) == 2
    with pytest.raises(ConfigError, match="targets"):  # a folder of random targets does not take paper ones
        evaluate(tmp_path / "ev", EvalConfig(**{**config.__dict__, "targets": "paper"}))
    fixed = cli("eval", "--task", "align", "--targets", "random", "--policies", "action_field", "--scenes", "1",
                "--checkpoint", str(SHIPPED_ALIGN), "--out", str(tmp_path / "ev2"))
    assert fixed.returncode != 0 and "paper's pose only" in fixed.stderr


def test_a_trial_to_a_users_pose_runs_the_shipped_target_conditioned_model(tmp_path):
    from policies.checkpoint import takes_target
    from policies.registry import task_checkpoint
    from robot_app.trial_cli import any_target_policy
    from trials.record import read_record

    shipped = task_checkpoint("action_field", "align", any_target=True)
    assert shipped.exists() and takes_target(shipped)
    assert any_target_policy("auto", None) == ("action_field", shipped)
    out = tmp_path / "trial"
    run = cli("run-trial", "--task", "align", "--garment", "tshirt", "--difficulty", "easy", "--seed", "2",
              "--target-pose", "0.05,-0.03,60", "--max-actions", "2", "--vertices", "150", "--out", str(out))
    assert run.returncode == 0, run.stderr
    assert "policy action_field" in run.stdout
    record = read_record(out)
    assert record.start["target"]["yaw_deg"] == 60.0 and not record.start["target"]["paper_pose"]
    assert len(record.end["ious"]) >= 2
