"""Training data (generation, store, pruning) and training of both networks."""

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import typer

from drivers.errors import ConfigError, PolicyError
from mock_hardware.physics import PHYSICS_VERSION
from policies.action_field import ActionFieldPolicy
from policies.augment import rotate
from policies.checkpoint import load_checkpoint
from robot_app.datagen import GenerationConfig, generate
from policies.spatial_action_map import SpatialActionMapPolicy, load_sam_checkpoint
from policies.store import DataStore, SceneRecord
from policies.train import train
from policies.train_config import PruneConfig, TrainConfig
from policies.training_data import TrainingData, prune_indices


def _scene(seed: int, n: int, rng) -> SceneRecord:
    mask = np.zeros((96, 128), bool)
    mask[30:70, 40:90] = True
    rgb = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    actions = np.column_stack([rng.uniform(40, 90, n), rng.uniform(30, 70, n), rng.uniform(-np.pi, np.pi, n), rng.uniform(3, 30, n)])
    return SceneRecord(rgb, mask, seed, 0, 0, 0.5, 0.4, {
        "action": actions, "coverage_delta": rng.uniform(-0.05, 0.1, n), "iou_delta": rng.uniform(-0.05, 0.1, n),
        "slid_m": rng.uniform(0, 0.2, n), "contact": np.ones(n, bool)})


@pytest.fixture
def synthetic_store(tmp_path):
    rng = np.random.default_rng(0)
    store = DataStore.create_or_open(tmp_path / "data", 96, 128, {"note": "synthetic"})
    for seed in range(6):
        store.append_scene(_scene(seed, 10, rng))
    return tmp_path / "data"


def test_store_appends_scenes_with_no_samples_and_truncates_a_half_written_scene(tmp_path):
    rng = np.random.default_rng(1)
    store = DataStore.create_or_open(tmp_path / "d", 96, 128, {})
    store.append_scene(_scene(0, 4, rng))
    store.append_scene(_scene(1, 0, rng))  # every pull of the scene was refused
    assert store.committed == {"scenes": 2, "samples": 4}
    # A kill after the rows were appended but before the commit: the next open drops them.
    store.group["samples/action"].append(np.zeros((3, 4), np.float32))
    reopened = DataStore.create_or_open(tmp_path / "d", 96, 128, {})
    assert reopened.group["samples/action"].shape == (4, 4)
    with pytest.raises(ConfigError, match="holds 128x96 images"):
        DataStore.create_or_open(tmp_path / "d", 64, 64, {})


def test_a_damaged_store_is_named_with_what_to_do_not_read_as_zeros(synthetic_store, tmp_path):
    import shutil

    lost = tmp_path / "lost"
    shutil.copytree(synthetic_store, lost)
    (lost / "scenes" / "rgb" / "c" / "0" / "0" / "0" / "0").unlink()  # zarr would read black images
    with pytest.raises(ConfigError, match=r"damaged: 1 chunk file\(s\) .* missing \(scenes/rgb/c/0/0/0/0\)"):
        DataStore.open(lost)
    corrupt = tmp_path / "corrupt"
    shutil.copytree(synthetic_store, corrupt)
    chunk = corrupt / "samples" / "coverage_delta" / "c" / "0"
    chunk.write_bytes(chunk.read_bytes()[:20])
    with pytest.raises(ConfigError, match="samples/coverage_delta could not be read .*git checkout"):
        DataStore.open(corrupt).read_samples()
    assert DataStore.open(synthetic_store).read_scenes()["rgb"].any()  # the store they were copied from reads
    # Rows that are all zeros (zarr's fill value, which it does not write by default) are stored all the same.
    black = DataStore.create_or_open(tmp_path / "black", 96, 128, {})
    scene = _scene(0, 3, np.random.default_rng(0))
    black.append_scene(SceneRecord(np.zeros_like(scene.rgb), scene.mask, 0, 0, 0, 0.5, 0.4, scene.samples))
    assert not DataStore.open(tmp_path / "black").read_scenes()["rgb"].any()


def test_a_new_store_appears_whole_and_a_folder_of_other_files_is_refused_untouched(tmp_path, monkeypatch):
    seen_while_building = []
    build = DataStore._build_empty

    def watching_build(path, *args):
        build(path, *args)
        seen_while_building.append((tmp_path / "d" / "zarr.json").exists())

    monkeypatch.setattr(DataStore, "_build_empty", staticmethod(watching_build))
    (tmp_path / "d").mkdir()  # an empty folder made beforehand is taken
    store = DataStore.create_or_open(tmp_path / "d", 96, 128, {"note": "x"})
    assert seen_while_building == [False]  # no reader sees a zarr.json before its format and counts exist
    assert DataStore.open(tmp_path / "d").format_version == store.format_version
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # nothing left beside it

    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a data store"):
        DataStore.create_or_open(tmp_path / "other", 96, 128, {})
    assert (tmp_path / "other" / "notes.txt").read_text() == "keep me"
    with pytest.raises(ConfigError, match="not a data store"):
        DataStore.create_or_open(tmp_path / "other" / "notes.txt", 96, 128, {})  # a file, not a folder


def test_held_out_scenes_stay_held_out_when_the_store_grows(tmp_path):
    from policies.training_data import held_out

    seeds = np.arange(0, 400)
    first = held_out(seeds[:200], 0.1, 0)
    grown = held_out(seeds, 0.1, 0)
    assert np.array_equal(first, grown[:200])  # each scene's lot is its own
    assert 0.05 < grown.mean() < 0.15
    assert not np.array_equal(grown, held_out(seeds, 0.1, 1))  # the split seed draws another split
    assert held_out(np.array([5, 6]), 0.1).sum() == 1  # always one of each, given two scenes
    assert held_out(np.array([5, 6]), 0.99).sum() == 1
    # Through the store: the grown store's validation scenes include the first one's.
    rng = np.random.default_rng(0)
    store = DataStore.create_or_open(tmp_path / "d", 96, 128, {})
    for seed in range(30):
        store.append_scene(_scene(seed, 2, rng))
    before = TrainingData(DataStore.open(tmp_path / "d"), TrainConfig(val_fraction=0.2)).val_seeds
    for seed in range(30, 60):
        store.append_scene(_scene(seed, 2, rng))
    after = TrainingData(DataStore.open(tmp_path / "d"), TrainConfig(val_fraction=0.2)).val_seeds
    assert before and set(before) <= set(after) and len(after) > len(before)


def test_outward_pulls_aim_near_outward_and_the_default_stays_uniform():
    from robot_app.datagen import pull_direction

    outward = np.array([0.0, -10.0])  # straight up in the image
    biased = GenerationConfig(outward_fraction=1.0, outward_spread_deg=30.0)
    angles = np.array([pull_direction(np.random.default_rng(i), outward, biased) for i in range(300)])
    assert np.all(np.abs(angles - (-np.pi / 2)) <= np.radians(30.0) + 1e-9)
    # The default is the paper's uniform draw, the very same numbers as before the option existed.
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    assert [pull_direction(rng_a, outward, GenerationConfig()) for _ in range(5)] == [
        float(rng_b.uniform(-np.pi, np.pi)) for _ in range(5)]
    mixed = GenerationConfig(outward_fraction=0.5, outward_spread_deg=30.0)
    near = [abs(pull_direction(np.random.default_rng(i), outward, mixed) + np.pi / 2) <= np.radians(30) for i in range(400)]
    assert 0.5 < np.mean(near) < 0.7  # half aimed, plus the uniform ones that land near by chance (1/12 of them)
    with pytest.raises(ConfigError, match="is not a share"):
        GenerationConfig(outward_fraction=1.5)


def test_a_store_from_before_the_outward_option_resumes_as_uniform():
    from robot_app.datagen import check_same_generation, store_attrs

    old = store_attrs(GenerationConfig())
    for key in ("outward_fraction", "outward_spread_deg"):
        del old["generation"][key]
    check_same_generation(Path("old"), old, store_attrs(GenerationConfig()))  # uniform, as it was made
    with pytest.raises(ConfigError, match="outward_fraction=0.0, not 0.7"):
        check_same_generation(Path("old"), old, store_attrs(GenerationConfig(outward_fraction=0.7)))


def test_a_store_made_with_the_first_physics_is_not_resumed_with_this_one():
    from robot_app.datagen import check_same_generation, store_attrs

    old = store_attrs(GenerationConfig())
    del old["physics_version"]  # the first stores recorded no version: physics version 1
    old["physics"] = {k: v for k, v in old["physics"].items() if k != "air_drag_kg_s_m2"}
    with pytest.raises(ConfigError, match=rf"another physics \(physics_version=1, not {PHYSICS_VERSION}\).*choose another --out"):
        check_same_generation(Path("old"), old, store_attrs(GenerationConfig()))


def test_a_store_that_records_its_physics_under_the_older_name_resumes():
    from robot_app.datagen import check_same_generation, store_attrs

    old = store_attrs(GenerationConfig())
    old["cell"] = {"version": old.pop("physics_version")}  # how stores recorded it before the rename
    check_same_generation(Path("old"), old, store_attrs(GenerationConfig()))
    old["cell"]["version"] = PHYSICS_VERSION - 1
    with pytest.raises(ConfigError, match="another physics"):
        check_same_generation(Path("old"), old, store_attrs(GenerationConfig()))


def test_a_store_made_before_the_in_view_label_grows_without_it_and_refuses_to_train_on_it(synthetic_store):
    store = DataStore.open(synthetic_store, mode="a")
    del store.group["samples/view_coverage_delta"]  # as stores made before Dec 18 are
    store.append_scene(_scene(6, 3, np.random.default_rng(2)))
    old = DataStore.open(synthetic_store)
    assert old.n_samples == 63 and np.isnan(old.read_samples()["view_coverage_delta"]).all()
    TrainingData(old, TrainConfig())  # its own label still trains
    with pytest.raises(ConfigError, match="has no view_coverage_delta label.*coverage_delta"):
        TrainingData(old, TrainConfig(label="view_coverage_delta"))


def test_a_state_baseline_leaves_each_states_labels_centred_and_prunes_by_the_gain(synthetic_store):
    store = DataStore.open(synthetic_store)
    gains, scene = store.read_samples()["coverage_delta"], store.read_samples()["scene"]
    keep_all = PruneConfig(drop_negative=False, keep_low_fraction=1.0)
    centred = TrainingData(store, TrainConfig(label_baseline="state", prune=keep_all))
    for s in np.unique(scene):
        assert centred.label[centred.scene == s] == pytest.approx(gains[scene == s] - gains[scene == s].mean(), abs=1e-6)
    # Pruning drops the pulls that lose, by their gain, before the baseline moves any label below zero.
    pruned = TrainingData(store, TrainConfig(label_baseline="state", prune=PruneConfig(keep_low_fraction=1.0)))
    assert len(pruned.label) == np.sum(gains >= 0) and (pruned.label < 0).any()
    with pytest.raises(ConfigError, match="label_baseline"):
        TrainConfig(label_baseline="scene")


def test_an_alignment_label_can_count_the_pulls_flattening_too(synthetic_store):
    store = DataStore.open(synthetic_store)
    samples = store.read_samples()
    keep_all = PruneConfig(drop_negative=False, keep_low_fraction=1.0)
    plain = TrainingData(store, TrainConfig(label="iou_delta", prune=keep_all))
    both = TrainingData(store, TrainConfig(label="iou_delta", coverage_weight=0.5, prune=keep_all))
    assert plain.label == pytest.approx(samples["iou_delta"], abs=1e-6)
    assert both.label == pytest.approx(samples["iou_delta"] + 0.5 * samples["coverage_delta"], abs=1e-6)
    # Pruning goes by the combined label: a pull that lost IoU but flattened enough is kept.
    pruned = TrainingData(store, TrainConfig(label="iou_delta", coverage_weight=0.5))
    assert len(pruned.label) > 0 and (pruned.label >= 0).all()
    rescued = (samples["iou_delta"] < 0) & (samples["iou_delta"] + 0.5 * samples["coverage_delta"] >= 0.005)
    assert rescued.any() and np.isin(np.flatnonzero(rescued), _kept_rows(pruned, samples)).all()
    assert TrainConfig(label="iou_delta", coverage_weight=0.5).label_name == "iou_delta + 0.5 coverage_delta"
    with pytest.raises(ConfigError, match="coverage_weight"):
        TrainConfig(coverage_weight=0.5)  # a smoothing label already is the coverage change
    with pytest.raises(ConfigError, match="coverage_weight"):
        TrainConfig(label="iou_delta", coverage_weight=-1.0)


def _kept_rows(data: TrainingData, samples: dict) -> np.ndarray:
    """The store rows a TrainingData kept, matched by each pull's action."""
    return np.flatnonzero((samples["action"][:, None, :] == data.action[None, :, :]).all(axis=2).any(axis=1))


def test_training_data_joins_several_stores(tmp_path):
    rng = np.random.default_rng(0)
    paths = []
    for name, seeds in (("a", range(0, 4)), ("b", range(10, 13))):
        store = DataStore.create_or_open(tmp_path / name, 96, 128, {})
        for seed in seeds:
            store.append_scene(_scene(seed, 5, rng))
        paths.append(tmp_path / name)
    stores = [DataStore.open(p) for p in paths]
    data = TrainingData(stores, TrainConfig(prune=PruneConfig(drop_negative=False, keep_low_fraction=1.0)))
    assert len(data.rgb) == 7 and len(data.label) == 35
    # A sample of the second store points at its own image.
    second = stores[1].read_samples()
    np.testing.assert_array_equal(data.scene[20:], second["scene"] + 4)
    np.testing.assert_array_equal(data.rgb[4], stores[1].read_scenes()["rgb"][0])
    store = DataStore.create_or_open(tmp_path / "c", 96, 128, {})
    store.append_scene(_scene(2, 5, rng))  # seed 2 is in store a too
    with pytest.raises(ConfigError, match="share scene seeds"):
        TrainingData([stores[0], DataStore.open(tmp_path / "c")], TrainConfig())
    # Stores of two physics versions: a store that records none is version 1's.
    store = DataStore.create_or_open(tmp_path / "d", 96, 128, {"physics_version": 2})
    store.append_scene(_scene(20, 5, rng))
    assert stores[0].physics_version == 1 and DataStore.open(tmp_path / "d").physics_version == 2
    assert DataStore.create_or_open(tmp_path / "e", 96, 128, {"cell": {"version": 3}}).physics_version == 3
    with pytest.raises(ConfigError, match=r"different physics \(versions \[1, 2\]\)"):
        TrainingData([stores[0], DataStore.open(tmp_path / "d")], TrainConfig())


def test_pruning_drops_negatives_and_keeps_a_share_of_low_values():
    labels = np.array([-0.1, -0.001] + [0.001] * 1000 + [0.05] * 10)
    kept = prune_indices(labels, PruneConfig(low_threshold=0.005, keep_low_fraction=0.3))
    assert not np.isin([0, 1], kept).any()
    assert set(range(1002, 1012)) <= set(kept.tolist())
    assert 250 < np.sum((kept >= 2) & (kept < 1002)) < 350


def test_flips_mirror_the_pull_with_the_image(synthetic_store):
    data = TrainingData(DataStore.open(synthetic_store), TrainConfig())
    idx = data.train_idx[:8]
    plain = data.batch(idx, None, 1.0)
    flipped = data.batch(idx, np.random.default_rng(3), 1.0, rotations=False)
    for i in range(len(idx)):
        x0, y0, t0 = plain["action"][i, :3].numpy()
        x1, y1, t1 = flipped["action"][i, :3].numpy()
        lr, tb = not np.isclose(x0, x1), not np.isclose(y0, y1)
        # The pull's end point moves with the pixels.
        end0 = np.array([x0 + np.cos(t0), y0 + np.sin(t0)])
        end1 = np.array([x1 + np.cos(t1), y1 + np.sin(t1)])
        expect = end0.copy()
        if lr:
            expect[0] = 127 - expect[0]
        if tb:
            expect[1] = 95 - expect[1]
        np.testing.assert_allclose(end1, expect, atol=1e-4)
        assert bool(flipped["mask"][i, int(round(y1)), int(round(x1))]) == bool(plain["mask"][i, int(round(y0)), int(round(x0))])


def test_a_turn_moves_the_pull_start_and_end_with_the_image():
    # Mark the pull's start and a point 12 px along its direction on an
    # otherwise uniform image; after the turn both marks must sit where the
    # turned action says they are.
    H, W = 96, 128
    mask = np.zeros((H, W), bool)
    mask[28:68, 40:88] = True
    action = np.array([70.0, 40.0, 0.3, 12.0], np.float32)
    rgb = np.zeros((H, W, 3), np.uint8)
    end = (action[0] + 12 * np.cos(action[2]), action[1] + 12 * np.sin(action[2]))
    cv2.circle(rgb, (int(round(action[0])), int(round(action[1]))), 2, (255, 0, 0), -1)
    cv2.circle(rgb, (int(round(end[0])), int(round(end[1]))), 2, (0, 255, 0), -1)
    for angle in (np.pi / 2, -2.0, 2.8):
        turned = rotate(rgb, mask, action, angle)
        assert turned is not None
        rgb_t, mask_t, a = turned
        def blob(channel):
            ys, xs = np.nonzero(rgb_t[:, :, channel] > 100)
            return xs.mean(), ys.mean()
        np.testing.assert_allclose(blob(0), a[:2], atol=1.0)
        np.testing.assert_allclose(blob(1), (a[0] + 12 * np.cos(a[2]), a[1] + 12 * np.sin(a[2])), atol=1.0)
        assert abs(int(mask_t.sum()) - int(mask.sum())) < 0.05 * mask.sum()
        assert a[3] == action[3]
    # A quarter turn of the 48x40 patch about its centre gives a 40x48 patch.
    _, mask_q, _ = rotate(rgb, mask, action, np.pi / 2)
    ys, xs = np.nonzero(mask_q)
    assert (xs.max() - xs.min() + 1, ys.max() - ys.min() + 1) in {(40, 48), (41, 48), (40, 49), (41, 49)}


def test_a_turn_of_several_pulls_moves_each_as_a_turn_of_one_does():
    mask = np.zeros((96, 128), bool)
    mask[28:68, 40:88] = True
    rgb = np.zeros((96, 128, 3), np.uint8)
    pulls = np.array([[70.0, 40.0, 0.3, 12.0], [50.0, 60.0, -2.0, 20.0], [80.0, 30.0, 3.0, 5.0]], np.float32)
    _, _, together = rotate(rgb, mask, pulls, 1.1)
    for i in range(len(pulls)):
        _, _, alone = rotate(rgb, mask, pulls[i], 1.1)
        np.testing.assert_allclose(together[i], alone, atol=1e-5)


def test_one_pass_per_image_gives_the_per_sample_loss(synthetic_store):
    # Without augmentation the grouped batch must see exactly the samples,
    # labels and images that the per-sample batches do.
    from policies.losses import action_field_loss
    from policies.network import ActionFieldNet, NetworkConfig

    data = TrainingData(DataStore.open(synthetic_store), TrainConfig())
    idx = data.train_idx
    groups = data.groups(idx)
    assert sorted(np.concatenate(groups).tolist()) == sorted(idx.tolist())
    assert all(len(set(data.scene[g].tolist())) == 1 for g in groups)
    torch.manual_seed(0)
    net = ActionFieldNet(NetworkConfig(width=128, height=96)).eval()
    grouped = data.scene_batch(groups, None, 10.0)
    assert grouped["rgb"].shape[0] == len(groups) and grouped["action"].shape[0] == len(idx)
    order = np.concatenate(groups)
    plain = data.batch(order, None, 10.0)
    with torch.no_grad():
        out_g = {k: v[grouped["image"]] for k, v in net(grouped["rgb"]).items()}
        loss_g = action_field_loss(out_g, grouped["mask"], grouped["action"], grouped["label"], net.config.d_base_px)
        loss_p = action_field_loss(net(plain["rgb"]), plain["mask"], plain["action"], plain["label"], net.config.d_base_px)
    for key in ("L_a", "L_b", "L_angle", "L_distance", "total"):
        assert float(loss_g[key]) == pytest.approx(float(loss_p[key]), rel=1e-4), key


def test_an_augmented_image_carries_all_of_its_pulls_along(synthetic_store):
    data = TrainingData(DataStore.open(synthetic_store), TrainConfig())
    groups = data.groups(data.train_idx)[:3]
    b = data.scene_batch(groups, np.random.default_rng(5), 1.0)
    for i, g in enumerate(np.concatenate(groups)):
        x, y = b["action"][i, :2].numpy()
        # Every pull still starts on its own (augmented) image's garment.
        assert bool(b["mask"][i, int(round(y)), int(round(x))])
        assert float(b["label"][i]) == pytest.approx(float(data.label[g]))
        assert float(b["action"][i, 3]) == pytest.approx(float(data.action[g, 3]))


def test_a_turn_that_pushes_the_garment_out_of_view_is_not_used():
    mask = np.zeros((96, 128), bool)
    mask[2:94, 10:120] = True  # fills the view: any large turn cuts it
    rgb = np.zeros((96, 128, 3), np.uint8)
    assert rotate(rgb, mask, np.array([60.0, 50.0, 0.0, 10.0]), np.pi / 4) is None


def test_a_resumed_run_trains_on_the_scenes_it_began_with_though_its_store_grew(synthetic_store, tmp_path):
    out, messages = tmp_path / "run", []
    train(synthetic_store, out, TrainConfig(epochs=1, batch_size=8, threads=1), progress=lambda _: None)
    rng = np.random.default_rng(5)
    grown = DataStore.open(synthetic_store, mode="a")
    grown.append_scenes([_scene(100, 7, rng), _scene(101, 7, rng)])
    assert grown.first_scenes(6).committed == {"scenes": 6, "samples": 60}
    train(synthetic_store, out, TrainConfig(epochs=2, batch_size=8, threads=1), progress=messages.append)
    data = load_checkpoint(out / "last.pt")[1]["extra"]["data"]
    assert (data["scenes"], data["samples"], data["scenes_per_store"]) == (6, 60, [6])
    assert any("2 scenes since" in m for m in messages)
    fresh = load_checkpoint(train(synthetic_store, tmp_path / "fresh", TrainConfig(epochs=1, batch_size=8, threads=1),
                                  progress=lambda _: None))[1]["extra"]["data"]
    assert (fresh["scenes"], fresh["samples"]) == (8, 74)
    other = tmp_path / "other"
    other_store = DataStore.create_or_open(other, 96, 128, {})
    other_store.append_scene(_scene(200, 5, rng))
    with pytest.raises(ConfigError, match="resume it with those --data stores"):
        train(other, out, TrainConfig(epochs=3, batch_size=8, threads=1), progress=lambda _: None)


@pytest.mark.parametrize("model", ["action_field", "spatial_action_map"])
def test_training_checkpoints_each_epoch_resumes_and_the_policy_loads(synthetic_store, tmp_path, model):
    config = TrainConfig(epochs=1, batch_size=8, threads=1, model=model)
    out = tmp_path / "run"
    last = train(synthetic_store, out, config, progress=lambda _: None)
    assert (out / "loss_curves.png").stat().st_size > 0 and (out / "loss_curves.csv").exists()
    assert (out / "labels.png").stat().st_size > 0
    net, payload = load_checkpoint(last, kind=model)
    assert payload["extra"]["epoch"] == 1 and payload["extra"]["data"]["scenes"] == 6
    before = {k: v.clone() for k, v in net.state_dict().items()}
    train(synthetic_store, out, TrainConfig(epochs=2, batch_size=8, threads=1, model=model), progress=lambda _: None)
    net2, payload2 = load_checkpoint(last, kind=model)
    assert payload2["extra"]["epoch"] == 2 and len(payload2["extra"]["history"]) == 2
    # Cosine schedule over 2 epochs: full rate, then half.
    assert [row["lr"] for row in payload2["extra"]["history"]] == pytest.approx([1e-3, 5e-4])
    assert any(not torch.equal(before[k], v) for k, v in net2.state_dict().items())
    # The map picture is for the action field only (the baseline has no per-pixel pull).
    assert (out / "val_maps.png").exists() == (model == "action_field")
    if model == "action_field":
        from robot_app.train_cli import export_checkpoint

        shipped = tmp_path / "ship" / "action_field.pt"
        export_checkpoint(sources=[last], dest=shipped, eval_dir=None)
        card = (tmp_path / "ship" / "action_field.md").read_text()
        assert "6 scenes, 60 labelled pulls" in card and "epochs: 2" in card
        assert "made with physics version 1" in card  # the synthetic store records none: the first one
        assert "`action_field_training/labels.png`" in card
        assert "mirror images" in card and "`action_field_single`" in card  # how it is run
        assert (tmp_path / "ship" / "action_field_training" / "val_maps.png").exists()
        evaluated = tmp_path / "eval"
        evaluated.mkdir()
        (evaluated / "results.md").write_text("| policy | tshirt hard |\n| --- | --- |\n| action_field | 0.5 |")
        export_checkpoint(sources=[last], dest=shipped, eval_dir=[evaluated])
        assert "| action_field | 0.5 |" in (tmp_path / "ship" / "action_field.md").read_text()
        with pytest.raises(typer.BadParameter, match="robot-app eval"):
            export_checkpoint(sources=[last], dest=shipped, eval_dir=[tmp_path / "nowhere"])
        payload3 = torch.load(shipped, weights_only=False)
        assert "optimizer" not in payload3 and payload3["model"]["encoder.conv1.weight"].dtype == torch.float16
        assert shipped.stat().st_size < 0.6 * last.stat().st_size
        assert isinstance(ActionFieldPolicy.from_checkpoint(shipped), ActionFieldPolicy)
        with pytest.raises(PolicyError, match="not a spatial_action_map one"):
            load_sam_checkpoint(last)
    else:
        assert isinstance(load_sam_checkpoint(last), SpatialActionMapPolicy)


def test_a_resumed_spatial_action_map_run_keeps_the_stack_it_began_with(synthetic_store, tmp_path):
    config = TrainConfig(epochs=1, batch_size=8, threads=1, model="spatial_action_map")
    last = train(synthetic_store, tmp_path / "run", config, progress=lambda _: None)
    payload = torch.load(last, weights_only=False)
    assert payload["extra"]["stack"]["zoom_out"] is True  # today's default
    # A run begun before the zoom fix, with another rotation count: resuming must not switch it to today's.
    payload["extra"]["stack"].update(zoom_out=False, rotations=8)
    torch.save(payload, last)
    train(synthetic_store, tmp_path / "run", TrainConfig(epochs=2, batch_size=8, threads=1, model="spatial_action_map"),
          progress=lambda _: None)
    resumed = torch.load(last, weights_only=False)["extra"]
    assert resumed["epoch"] == 2 and resumed["stack"]["zoom_out"] is False and resumed["stack"]["rotations"] == 8
    assert load_sam_checkpoint(last).stack.rotations == 8


def test_fine_tuning_starts_from_the_given_weights_with_a_fresh_schedule(synthetic_store, tmp_path):
    from policies.network import ActionFieldNet, NetworkConfig
    from policies.checkpoint import save_checkpoint
    from policies.model_card import write_model_card

    source = train(synthetic_store, tmp_path / "source", TrainConfig(epochs=2, batch_size=8, threads=1), progress=lambda _: None)
    src_net, _ = load_checkpoint(source)
    # With a zero learning rate the fine-tuned weights are the source's exactly.
    still = TrainConfig(epochs=1, batch_size=8, threads=1, lr=0.0, lr_schedule="constant")
    tuned = train(synthetic_store, tmp_path / "tuned", still, init_from=source, progress=lambda _: None)
    net, payload = load_checkpoint(tuned)
    for (name, a), b in zip(src_net.named_parameters(), net.parameters()):
        assert torch.equal(a, b), name
    assert payload["extra"]["epoch"] == 1 and len(payload["extra"]["history"]) == 1  # its own schedule
    assert payload["extra"]["init_from"] == str(source)
    # A resumed fine-tune still says what it began from.
    train(synthetic_store, tmp_path / "tuned", TrainConfig(epochs=2, batch_size=8, threads=1), progress=lambda _: None)
    _, resumed = load_checkpoint(tuned)
    assert resumed["extra"]["epoch"] == 2 and resumed["extra"]["init_from"] == str(source)
    write_model_card(tmp_path / "card.md", "tuned.pt", resumed)
    assert f"started from the weights of `{source}`" in (tmp_path / "card.md").read_text()
    # A network of another resolution, or both starting points at once, is refused with what to do.
    small = tmp_path / "small.pt"
    save_checkpoint(small, ActionFieldNet(NetworkConfig(width=64, height=48)))
    with pytest.raises(ConfigError, match="64x48 px but the data is 128x96"):
        train(synthetic_store, tmp_path / "bad", still, init_from=small, progress=lambda _: None)
    with pytest.raises(ConfigError, match="not both"):
        train(synthetic_store, tmp_path / "bad2", still, init_from=source, backbone_weights=small, progress=lambda _: None)
    # An ensemble is several networks: fine-tuning starts from one of them.
    from policies.ensemble import ActionFieldEnsemble

    ensemble = tmp_path / "ensemble.pt"
    save_checkpoint(ensemble, ActionFieldEnsemble([src_net, net]))
    with pytest.raises(ConfigError, match="ensemble of 2 models"):
        train(synthetic_store, tmp_path / "bad3", still, init_from=ensemble, progress=lambda _: None)


def test_the_config_network_section_shapes_the_trained_network(synthetic_store, tmp_path):
    from policies.train_config import load_train_config

    toml = tmp_path / "light.toml"
    toml.write_text("[train]\nepochs = 1\nbatch_size = 8\nthreads = 1\n\n[network]\n"
                    "decoder_channels = [32, 16, 16, 8, 8]\nscore_channels = [8, 8, 8]\n")
    config = load_train_config(toml)
    last = train(synthetic_store, tmp_path / "run", config, progress=lambda _: None)
    net, payload = load_checkpoint(last)
    assert net.config.decoder_channels == (32, 16, 16, 8, 8) and net.config.score_channels == (8, 8, 8)
    assert (net.config.width, net.config.height) == (128, 96)  # from the data
    assert payload["extra"]["train_config"]["network"]["decoder_channels"] == [32, 16, 16, 8, 8]
    policy = ActionFieldPolicy.from_checkpoint(last)
    assert policy.net.decoder.out_channels == 8
    # A mistyped key or a resolution is refused when the config is read, with what to do.
    toml.write_text("[network]\ndecoder_channel = [32, 16, 16, 8, 8]\n")
    with pytest.raises(ConfigError, match="unknown keys decoder_channel; known: .*decoder_channels"):
        load_train_config(toml)
    toml.write_text("[network]\ndecoder_channels = [32, 16]\n")
    with pytest.raises(ConfigError, match="decoder_channels needs 5 widths"):
        load_train_config(toml)
    toml.write_text("[network]\nwidth = 64\n")
    with pytest.raises(ConfigError, match="come from the data"):
        load_train_config(toml)
    with pytest.raises(ConfigError, match="brings its own network"):
        train(synthetic_store, tmp_path / "tuned", config, init_from=last, progress=lambda _: None)


def test_generation_labels_real_pulls_and_resumes(tmp_path):
    config = GenerationConfig(categories=("towel",), hard_fraction=0.0, pulls_per_scene=2, vertices=200)
    store = generate(tmp_path / "gen", [3], config, workers=1)
    assert store.n_scenes == 1 and 1 <= store.n_samples <= 2
    samples = store.read_samples()
    assert np.all(np.abs(samples["coverage_delta"]) < 1.0) and samples["action"].shape[1] == 4
    # A flat-laid towel's pulls stay in view: what the camera sees changes as the projected area does.
    assert samples["view_coverage_delta"] == pytest.approx(samples["coverage_delta"], abs=0.02)
    assert store.attrs["physics"]["elastic_damping"] > 0 and store.attrs["generation"]["categories"] == ["towel"]
    again = generate(tmp_path / "gen", [3, 4], config, workers=1)
    assert sorted(again.scene_seeds()) == [3, 4]  # seed 3 was not generated twice
    with pytest.raises(ConfigError, match="training seeds"):
        generate(tmp_path / "gen", [1_000_001], config)
    # Other options would make the store's description of its samples untrue: refused, nothing appended.
    with pytest.raises(ConfigError, match="generation.pulls_per_scene=2, not 3"):
        generate(tmp_path / "gen", [5], replace(config, pulls_per_scene=3))
    assert sorted(DataStore.open(tmp_path / "gen").scene_seeds()) == [3, 4]


def test_generation_through_a_local_ray_instance_matches_the_local_workers(tmp_path):
    config = GenerationConfig(categories=("towel",), hard_fraction=0.0, pulls_per_scene=2, vertices=200)
    local = generate(tmp_path / "local", [5, 6], config, workers=1)
    seen = []
    remote = generate(tmp_path / "ray", [5, 6], config, workers=2, ray_address="local",
                      progress=lambda n, samples, s: seen.append(n))
    assert sorted(remote.scene_seeds()) == [5, 6] and sum(seen) == 2
    # A scene depends only on its seed: the same labels whichever process made it.
    by_seed = {}
    for store in (local, remote):
        scenes, samples = store.read_scenes(), store.read_samples()
        for i, seed in enumerate(scenes["seed"]):
            by_seed.setdefault(int(seed), []).append(np.sort(samples["coverage_delta"][samples["scene"] == i]))
    for seed, (a, b) in by_seed.items():
        np.testing.assert_allclose(a, b, atol=1e-6)
    with pytest.raises(ConfigError, match="could not use the Ray cluster"):
        generate(tmp_path / "none", [7], config, ray_address="ray://127.0.0.1:1")


def test_rim_outwardness_tells_an_outward_field_from_a_constant_one():
    from policies.map_figure import edge_outwardness

    H, W = 40, 40
    mask = np.zeros((1, H, W), bool)
    mask[0, 10:30, 10:30] = True
    ys, xs = np.mgrid[0:H, 0:W].astype(float)
    out_angle = np.arctan2(ys - 19.5, xs - 19.5)[None]
    outward = {"sin": np.sin(out_angle), "cos": np.cos(out_angle)}
    inward = {"sin": -np.sin(out_angle), "cos": -np.cos(out_angle)}
    constant = {"sin": np.ones((1, H, W)), "cos": np.zeros((1, H, W))}
    assert edge_outwardness(outward, mask) == pytest.approx(1.0, abs=1e-6)
    assert edge_outwardness(inward, mask) == pytest.approx(-1.0, abs=1e-6)
    assert abs(edge_outwardness(constant, mask)) < 0.05


@pytest.mark.parametrize("kind, key, shipped", [("action_field", "checkpoint", "action_field.pt"),
                                                ("spatial_action_map", "sam_checkpoint", "spatial_action_map.pt")])
def test_the_model_card_says_when_its_evaluation_ran_on_the_training_checkpoint(tmp_path, kind, key, shipped):
    import json

    from policies.model_card import write_model_card

    evaluated = tmp_path / "eval"
    evaluated.mkdir()
    (evaluated / "results.md").write_text("| policy | towel easy |")
    payload = {"kind": kind, "extra": {}, "network": {}}
    (evaluated / "config.json").write_text(json.dumps({key: "runs/x/last.pt"}))
    card = write_model_card(tmp_path / "card.md", shipped, payload, [evaluated]).read_text()
    assert f"The {kind} network was evaluated from the training checkpoint `runs/x/last.pt`" in card
    (evaluated / "config.json").write_text(json.dumps({key: f"policies/checkpoints/{shipped}"}))
    assert "training checkpoint" not in write_model_card(tmp_path / "card.md", shipped, payload, [evaluated]).read_text()


def test_data_summary_counts_the_first_scenes_and_their_gains(synthetic_store):
    from policies.store import label_summary
    from robot_app.cli import app
    from typer.testing import CliRunner

    store = DataStore.open(synthetic_store)
    gains = store.read_samples()["coverage_delta"]
    first = label_summary(store, first_scenes=2)
    assert first["scenes"] == 2 and first["pulls"] == 20 and first["hard_scenes"] == 2
    assert first["mean"] == pytest.approx(gains[:20].mean())
    assert first["share_gain"] == pytest.approx(np.mean(gains[:20] > 0.005))
    result = CliRunner().invoke(app, ["data", "summary", str(synthetic_store)])
    assert result.exit_code == 0 and "6 scenes (6 hard), 60 labelled pulls" in result.stdout
    assert "in-view" not in result.stdout  # these scenes carry no in-view label
    ious = store.read_samples()["iou_delta"]
    assert f"IoU gain with the paper's target: mean {ious.mean():+.4f}, sd {ious.std():.4f}" in result.stdout
    assert "touches the image border: 0%" in result.stdout
    scene = _scene(0, 10, np.random.default_rng(3))
    scene.samples["view_coverage_delta"] = scene.samples["coverage_delta"] - 0.01
    both = DataStore.create_or_open(synthetic_store.parent / "both", 96, 128, {})
    both.append_scene(scene)
    result = CliRunner().invoke(app, ["data", "summary", str(synthetic_store.parent / "both")])
    assert "in-view coverage gain" in result.stdout
    assert "in-view against projected gain: correlation 1.000, mean difference 0.0100" in result.stdout


def test_a_data_fraction_keeps_whole_seeds_in_store_order():
    from policies.train_config import TrainConfig
    from policies.training_data import first_seeds

    scene_seed = np.array([7, 7, 3, 9, 9, 9, 1])  # rows of a store: seed 7 has two states, seed 9 three
    samples = {"scene": np.array([0, 1, 1, 2, 3, 4, 5, 6]), "coverage_delta": np.arange(8.0)}
    half = first_seeds(scene_seed, samples, 0.5)  # seeds 7 and 3, the first two of four
    assert half["scene"].tolist() == [0, 1, 1, 2]
    assert first_seeds(scene_seed, samples, 1.0)["scene"].tolist() == samples["scene"].tolist()
    # Pinned to the first three seeds (7, 3, 9): a store that grew past them gives the same points.
    assert first_seeds(scene_seed, samples, 1.0, max_seeds=3)["scene"].tolist() == [0, 1, 1, 2, 3, 4, 5]
    assert first_seeds(scene_seed, samples, 0.5, max_seeds=3)["scene"].tolist() == [0, 1, 1, 2]
    with pytest.raises(ConfigError, match="only 4 scene seeds"):
        first_seeds(scene_seed, samples, 1.0, max_seeds=5)
    with pytest.raises(ConfigError, match="data_fraction"):
        TrainConfig(data_fraction=0.0)


@pytest.mark.parametrize("train_config, mirror_average", [({"label": "coverage_delta"}, True),
                                                           ({"label": "iou_delta"}, False),
                                                           ({"label": "iou_delta", "conditioned": True}, True)])
def test_the_model_card_names_the_inference_the_policy_runs(tmp_path, train_config, mirror_average):
    from policies.model_card import write_model_card

    payload = {"kind": "action_field", "extra": {"train_config": train_config}, "network": {}}
    card = write_model_card(tmp_path / "card.md", "m.pt", payload).read_text()
    assert ("three mirror images" in card) is mirror_average
    assert ("runs the one-image pass" in card) is not mirror_average


def test_a_ranking_never_chooses_a_pull_its_model_could_not_value():
    from policies.ranking import ranking_of

    # The first pull, the best, lies outside every copy the model sees: the choice falls to the best valued one.
    r = ranking_of([(np.array([np.nan, 0.1, 0.2]), np.array([0.05, 0.0, 0.045])),
                    (np.array([0.3, 0.1]), np.array([0.02, 0.01]))])
    assert r.states == 2 and r.within_001 == 1.0 and r.regret == pytest.approx(0.0025)
    assert r.chance_within_001 == pytest.approx((2 / 3 + 1.0) / 2)


@pytest.mark.parametrize("model", ["action_field", "spatial_action_map"])
def test_bf16_autocast_keeps_fp32_weights_and_scores_a_batch_as_fp32_does(synthetic_store, tmp_path, model):
    from policies.spatial_action_map import StackConfig
    from policies.store import DataStore
    from policies.train import _epoch
    from policies.training_data import TrainingData

    trained = {}
    for bf16 in (False, True):
        last = train(synthetic_store, tmp_path / str(bf16), TrainConfig(epochs=1, batch_size=8, threads=1, model=model,
                                                                         bf16=bf16), progress=lambda _: None)
        trained[bf16] = load_checkpoint(last, kind=model)[0]
    fp32, bf16 = trained[False].state_dict(), trained[True].state_dict()
    assert all(v.dtype == fp32[k].dtype for k, v in bf16.items())  # autocast keeps the master weights in fp32
    assert any(not torch.equal(fp32[k], v) for k, v in bf16.items())  # the forward pass did run in bf16
    # The same network on the same held-out batches: the bf16 forward pass gives the fp32 losses to a few per cent.
    config = TrainConfig(batch_size=8, threads=1, model=model)
    data = TrainingData([DataStore.open(synthetic_store)], config)
    losses = {flag: _epoch(trained[False], data, data.val_idx, replace(config, bf16=flag), None,
                           np.random.default_rng(0), StackConfig()) for flag in (False, True)}
    assert np.isfinite(losses[True]["total"]) and losses[True]["total"] == pytest.approx(losses[False]["total"], rel=0.03)


@pytest.mark.parametrize("native", [True, False])
def test_bf16_on_a_cpu_without_bf16_units_warns_before_training_that_fp32_is_faster(synthetic_store, tmp_path,
                                                                                     monkeypatch, native):
    import policies.train as training

    class FirstMessage(Exception):
        pass

    def stop_at_first(message: str) -> None:
        raise FirstMessage(message)

    monkeypatch.setattr(training, "cpu_has_native_bf16", lambda: native)
    first = {}
    for bf16 in (True, False):
        with pytest.raises(FirstMessage) as message:
            train(synthetic_store, tmp_path / str(bf16), TrainConfig(epochs=1, threads=1, bf16=bf16),
                  progress=stop_at_first)
        first[bf16] = str(message.value)
    assert (first[True] == training.BF16_EMULATED_WARNING) is (not native)
    assert "--fp32" in training.BF16_EMULATED_WARNING
    assert first[False] != training.BF16_EMULATED_WARNING


def test_the_train_command_takes_another_seed_for_another_run_of_the_recipe(synthetic_store, tmp_path):
    from typer.testing import CliRunner

    from robot_app.cli import app

    def run(seed: int) -> dict:
        out = tmp_path / f"seed{seed}"
        result = CliRunner().invoke(app, ["train", "--data", str(synthetic_store), "--out", str(out), "--epochs", "1",
                                          "--batch-size", "4", "--threads", "1", "--seed", str(seed)])
        assert result.exit_code == 0, result.output
        net, payload = load_checkpoint(out / "last.pt")
        assert payload["extra"]["train_config"]["seed"] == seed
        return net.state_dict()

    first, second = run(0), run(1)
    # Another seed draws other initial weights and batches: another member for an ensemble, not a copy.
    assert any(not torch.equal(first[k], second[k]) for k in first if first[k].is_floating_point())


def test_the_train_command_sets_the_ranking_weight_and_refuses_a_negative_one(synthetic_store, tmp_path):
    import csv

    from typer.testing import CliRunner

    from robot_app.cli import app

    out = tmp_path / "rank"
    args = ["train", "--data", str(synthetic_store), "--out", str(out), "--epochs", "1", "--batch-size", "4",
            "--threads", "1"]
    result = CliRunner().invoke(app, args + ["--lambda-rank", "0.25"])
    assert result.exit_code == 0, result.output
    _, payload = load_checkpoint(out / "last.pt")
    assert payload["extra"]["train_config"]["loss"]["lambda_rank"] == 0.25
    with open(out / "loss_curves.csv") as f:
        assert "train_L_rank" in next(csv.DictReader(f))  # the term was in the loss, not just in the config

    refused = CliRunner().invoke(app, args[:4] + [str(tmp_path / "negative")] + args[5:] + ["--lambda-rank", "-1"])
    assert refused.exit_code != 0
    assert "lambda-rank" in refused.output
    assert not (tmp_path / "negative").exists()


def test_a_model_that_reads_height_trains_on_stores_that_keep_it_and_starts_from_a_plain_one(synthetic_store, tmp_path):
    from policies.network import height_channel

    rng = np.random.default_rng(3)
    heights = DataStore.create_or_open(tmp_path / "heights", 96, 128, {"note": "synthetic"}, heights=True)
    piles = []
    for seed in range(100, 106):
        scene = _scene(seed, 10, rng)
        scene.height = np.where(scene.mask, rng.uniform(0.0, 0.05, scene.mask.shape), 0.0).astype(np.float32)
        piles.append(scene.height)
        heights.append_scene(scene)
    config = TrainConfig(epochs=1, batch_size=8, threads=1, height_input=True)
    data = TrainingData(DataStore.open(tmp_path / "heights"), config)
    # The network's input carries the height channel (half-millimetre steps) after the colour image.
    images = data.network_images(np.arange(6))
    assert images.shape == (6, 96, 128, 4)
    assert np.array_equal(images[..., 3], height_channel(np.stack(piles)))
    batch = data.batch(data.train_idx[:4], np.random.default_rng(0), 1.0)
    assert batch["rgb"].shape[1] == 4
    # From the plain synthetic model, the height channel joins with zero weights.
    plain = train(synthetic_store, tmp_path / "plain", TrainConfig(epochs=1, batch_size=8, threads=1), progress=lambda _: None)
    tuned = train(tmp_path / "heights", tmp_path / "tuned", config, init_from=plain, progress=lambda _: None)
    net, payload = load_checkpoint(tuned)
    assert net.config.height_input and net.config.in_channels == 4
    from policies.model_card import write_model_card

    write_model_card(tmp_path / "card.md", "tuned.pt", payload)
    assert "the cloth's height above the table" in (tmp_path / "card.md").read_text()
    with pytest.raises(ConfigError, match="has none: generate with `robot-app data expert --heights`"):
        train([tmp_path / "heights", synthetic_store], tmp_path / "mixed", config, progress=lambda _: None)
    # A colour-only model trains on a store with heights beside one without.
    mixed = TrainingData([DataStore.open(tmp_path / "heights"), DataStore.open(synthetic_store)],
                         TrainConfig(epochs=1, batch_size=8, threads=1))
    assert mixed.network_images(np.arange(12)).shape == (12, 96, 128, 3)
    # A colour-only run from it starts from what it gives a flat cloth, and says so.
    said: list[str] = []
    colour = train(tmp_path / "heights", tmp_path / "again", TrainConfig(epochs=1, batch_size=8, threads=1),
                   init_from=tuned, progress=said.append)
    assert not load_checkpoint(colour)[0].config.height_input
    assert any("its height channel dropped" in line for line in said)
    with pytest.raises(ConfigError, match="height_input is for the action field"):
        TrainConfig(height_input=True, model="spatial_action_map")


@pytest.mark.parametrize("section, setting, message", [
    ("train", "lr = -1.0", "lr -1.0 and weight_decay .* must each be 0 or more"),
    ("train", "epochs = 0", "must each be at least 1"),
    ("train", "val_fraction = 1.0", "val_fraction 1.0 must lie in"),
    ("loss", "lambda_s = -25.0", "loss weights cannot be negative: lambda_s -25.0"),
    ("loss", "rank_temperature = 0.0", "rank_temperature 0.0 above 0"),
])
def test_a_training_config_that_cannot_train_is_refused_when_read(tmp_path, section, setting, message):
    from policies.train_config import load_train_config

    toml = tmp_path / "bad.toml"
    toml.write_text(f"[{section}]\n{setting}\n")
    with pytest.raises(ConfigError, match=message):
        load_train_config(toml)
