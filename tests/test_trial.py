import collections
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from drivers.errors import ConfigError
from drivers.workspace import Workspace
from policies.heuristic import HeuristicPolicy
from robot_app.trial_setup import SimTrialSetup, sim_trial_runner
from trials.record import read_record
from trials.runner import TrialConfig
from trials.segmentation import Background, SegmentationError, segment
from trials.stopping import StopRule

ROOT = Path(__file__).resolve().parents[1]


def rrd_rows(path: Path) -> dict[str, int]:
    counts: collections.Counter = collections.Counter()
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static:
            continue
        counts[str(chunk.entity_path)] += chunk.num_rows
    return dict(counts)


def test_stop_rule():
    rule = StopRule(max_actions=10, plateau_epsilon=0.01, plateau_actions=3, target_value=0.95)
    assert rule.reason([0.5], 0) is None
    assert "target" in rule.reason([0.5, 0.96], 1)
    assert "10 actions" in rule.reason([0.5 + 0.02 * i for i in range(11)], 10)
    # Plateau: the last 3 actions gained at most epsilon over the best before them.
    assert rule.reason([0.5, 0.6, 0.605, 0.61, 0.608], 4).startswith("plateau")
    assert rule.reason([0.5, 0.6, 0.605, 0.61, 0.62], 4) is None
    assert StopRule(plateau_actions=0).reason([0.5] * 5, 4) is None


def test_short_trial_logs_every_step_and_image_coverage_tracks_the_simulator(tmp_path):
    setup = SimTrialSetup(garment="tshirt", difficulty="hard", seed=3)
    config = TrialConfig(stop=StopRule(max_actions=2, plateau_actions=0, target_value=None))
    result = sim_trial_runner(setup, HeuristicPolicy(), tmp_path / "t", config).run()
    assert result.actions == 2 and result.stop_reason == "2 actions made"
    record = read_record(tmp_path / "t")
    assert not record.interrupted
    assert [s["step"] for s in record.steps] == [0, 1, 2]
    for step in record.steps:
        assert abs(step["coverage"] - step["coverage_truth"]) < 0.02
    for step in record.steps[1:]:
        assert step["pull"]["contact_made"]
        assert {"capture", "segment", "policy", "execute"} <= set(step["timings_ms"])
    rows = rrd_rows(tmp_path / "t" / "trial.rrd")
    for entity in ("/camera/rgb", "/camera/depth", "/camera/mask", "/metrics/coverage"):
        assert rows[entity] == 3
    for entity in ("/policy/score", "/policy/angle", "/policy/distance", "/camera/rgb/field", "/camera/rgb/top5", "/camera/rgb/chosen", "/arm/tcp_path"):
        assert rows[entity] == 2
    assert rows["/arm/force_n"] > 20


class _InterruptAfter:
    """A policy that behaves like the heuristic, then the user presses Ctrl-C."""

    name = "interrupting"

    def __init__(self, calls: int) -> None:
        self.calls, self.inner = calls, HeuristicPolicy()

    def act(self, frame, mask, k=5):
        self.calls -= 1
        if self.calls < 0:
            raise KeyboardInterrupt
        return self.inner.act(frame, mask, k)


def test_interrupted_trial_keeps_the_finished_steps(tmp_path):
    setup = SimTrialSetup(garment="towel", difficulty="easy", seed=2)
    runner = sim_trial_runner(setup, _InterruptAfter(1), tmp_path / "t", TrialConfig(stop=StopRule(plateau_actions=0)))
    with pytest.raises(KeyboardInterrupt):
        runner.run()
    record = read_record(tmp_path / "t")
    assert record.interrupted and record.stop_reason == "interrupted: Ctrl-C (SIGINT)"
    assert record.end["cleared"]  # the arm went to its clear pose on the way out
    assert [s["step"] for s in record.steps] == [0, 1]
    assert rrd_rows(tmp_path / "t" / "trial.rrd")["/camera/rgb"] == 2


def test_dry_run_plans_without_moving(tmp_path):
    setup = SimTrialSetup(garment="towel", difficulty="easy", seed=2)
    runner = sim_trial_runner(setup, HeuristicPolicy(), tmp_path / "t", TrialConfig(dry_run=True, stop=StopRule(max_actions=2, plateau_actions=0)))
    before = runner.arm.cell.vertices.copy()
    result = runner.run()
    assert result.actions == 2
    assert np.allclose(before, runner.arm.cell.vertices)
    steps = read_record(tmp_path / "t").steps
    assert "command" in steps[1] and "pull" not in steps[1]


class _TwoPulls:
    """Always ranks the same two pulls: one at the garment's centre, one 40 px beside it."""

    name = "two_pulls"

    def act(self, frame, mask, k=5):
        from policies.base import PolicyDecision
        from drivers.types import PullAction

        ys, xs = np.nonzero(mask)
        cx, cy = float(np.median(xs)), float(np.median(ys))
        first, second = PullAction(cx, cy, 0.0, 30.0, 1.0), PullAction(cx + 40.0, cy, 0.0, 30.0, 0.5)
        return PolicyDecision(first, [first, second])


def test_a_pull_that_gained_nothing_is_tried_again_only_when_nothing_else_is_left(tmp_path):
    # Dry runs never move the cloth, so every pull gains nothing.
    setup = SimTrialSetup(garment="towel", difficulty="easy", seed=2)
    stop = StopRule(max_actions=3, plateau_actions=0)
    runner = sim_trial_runner(setup, _TwoPulls(), tmp_path / "t", TrialConfig(dry_run=True, stop=stop))
    runner.run()
    record = read_record(tmp_path / "t")
    starts = [round(s["action"]["x_px"] - record.steps[1]["action"]["x_px"]) for s in record.steps[1:]]
    assert starts == [0, 40, 0]  # the second pull moves away; the third has only repeats left, best first
    notes = [line for line in (tmp_path / "t" / "trial.jsonl").read_text().splitlines() if '"repeat"' in line]
    assert len(notes) == 2 and "1 of 2 candidates" in notes[0] and "2 of 2 candidates" in notes[1]
    # With the rule off the policy's best is repeated.
    runner = sim_trial_runner(setup, _TwoPulls(), tmp_path / "off", TrialConfig(dry_run=True, stop=stop, repeat_radius_px=0))
    runner.run()
    steps = read_record(tmp_path / "off").steps
    assert [s["action"]["x_px"] for s in steps[1:]] == [steps[1]["action"]["x_px"]] * 3


class _TriedTwoPulls(_TwoPulls):
    """The same two pulls, ranked as the oracle ranks: by what each did when tried."""

    name = "tried_two_pulls"
    ranks_by_outcome = True


def test_a_policy_that_ranks_by_tried_outcomes_keeps_its_order_under_the_repeat_rule(tmp_path):
    # The oracle's best is the best it measured: moving it last would execute a pull it knows is worse.
    setup = SimTrialSetup(garment="towel", difficulty="easy", seed=2)
    stop = StopRule(max_actions=3, plateau_actions=0)
    runner = sim_trial_runner(setup, _TriedTwoPulls(), tmp_path / "t", TrialConfig(dry_run=True, stop=stop))
    runner.run()
    steps = read_record(tmp_path / "t").steps
    assert [s["action"]["x_px"] for s in steps[1:]] == [steps[1]["action"]["x_px"]] * 3
    assert '"repeat"' not in (tmp_path / "t" / "trial.jsonl").read_text()


def test_actions_outside_the_workspace_are_refused_and_logged(tmp_path):
    setup = SimTrialSetup(garment="towel", difficulty="easy", seed=2)
    runner = sim_trial_runner(setup, HeuristicPolicy(), tmp_path / "t", TrialConfig(stop=StopRule(max_actions=3, plateau_actions=0)))
    runner.arm.workspace = Workspace((-0.01, -0.01, -0.01), (0.01, 0.01, 1.0))  # nothing on the table is reachable
    result = runner.run()
    assert result.actions == 0
    assert result.stop_reason.startswith("no executable action")
    assert read_record(tmp_path / "t").end["stop_reason"].startswith("no executable action")
    assert rrd_rows(tmp_path / "t" / "trial.rrd")["/log"] >= 5


def test_segmentation_errors_and_border_flag():
    from mock_hardware.cell import SimCell
    from mock_hardware.drivers import MockCamera
    from mock_hardware.garments import catalogue_outline

    cell = SimCell(catalogue_outline("towel"))
    with MockCamera(cell) as camera:
        background = Background.from_frame(camera.capture_background())
        with pytest.raises(SegmentationError, match="no garment in view"):
            segment(camera.capture_background(), background)
        assert not segment(camera.capture(), background).touches_border
        cell.place_garment(np.array([0.6, 0.0]), 0.0)  # half off the right edge
        assert segment(camera.capture(), background).touches_border
        with pytest.raises(ConfigError, match="resolution"):
            segment(camera.capture(), Background(background.rgb[:10], background.depth_m[:10]))


def test_segmentation_fills_specks_it_missed_but_not_table_seen_through_a_gap():
    from drivers.types import CameraIntrinsics, Frame

    h, w = 480, 640
    table = np.full((h, w, 3), 200, np.uint8)
    background = Background(table, np.full((h, w), 1.0, np.float32))
    garment = np.zeros((h, w), bool)
    garment[100:400, 150:500] = True
    garment[200:300, 250:400] = False  # table seen through a gap a fold closed over: 100 x 150 px
    missed = garment.copy()
    missed[150:153, 200:203] = False  # a speck whose colour matched the table
    rgb = table.copy()
    rgb[missed] = (40, 60, 200)
    frame = Frame(rgb, np.full((h, w), 1.0, np.float32), CameraIntrinsics(w, h, 600.0, 600.0, w / 2, h / 2), 0.0)
    mask = segment(frame, background).mask
    assert mask[151, 201]  # the speck is filled
    assert not mask[220:280, 270:380].any()  # the gap is not
    assert abs(int(mask.sum()) - int(garment.sum())) < 0.01 * garment.sum()


def test_segmentation_colour_test_is_the_lab_distance_against_the_threshold():
    import cv2

    from trials.segmentation import differs_in_colour

    rng = np.random.default_rng(0)
    table = np.full((120, 160, 3), 180, np.uint8)
    # Colours near the table's, many of them within a few units of the threshold.
    rgb = np.clip(table.astype(int) + rng.integers(-14, 15, table.shape), 0, 255).astype(np.uint8)
    distance = np.linalg.norm(cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
                              - cv2.cvtColor(table, cv2.COLOR_RGB2LAB).astype(np.float32), axis=2)
    assert ((distance > 17) & (distance <= 18)).sum() > 100  # the test is near its threshold somewhere
    background = Background(table, np.ones(table.shape[:2], np.float32))
    assert np.array_equal(differs_in_colour(rgb, background, 18.0), distance > 18.0)


def test_run_trial_and_replay_summary_from_the_command_line(tmp_path):
    out = tmp_path / "trial"
    cmd = [sys.executable, "-m", "robot_app.cli"]
    run = subprocess.run(cmd + ["run-trial", "--garment", "skirt", "--seed", "1", "--max-actions", "1", "--out", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "stopped: 1 actions made" in run.stdout
    summary = subprocess.run(cmd + ["replay", str(out), "--summary"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert summary.returncode == 0, summary.stderr
    lines = [line for line in summary.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert len(lines) == 2 and summary.stdout.splitlines()[-1] == "stopped: 1 actions made"
    record = out / "trial.jsonl"  # as a trial still running (or killed) leaves it: no end line
    kept = [line for line in record.read_text().splitlines(keepends=True) if '"kind": "end"' not in line]
    record.write_text("".join(kept))
    running = subprocess.run(cmd + ["replay", str(out), "--summary"], cwd=ROOT, capture_output=True, text=True,
                             timeout=60)
    assert running.returncode == 0
    assert running.stdout.splitlines()[-1].startswith("no end line yet: the trial is still running")
    missing = subprocess.run(cmd + ["replay", str(tmp_path / "nope"), "--summary"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2 and "no trial record" in missing.stderr


@pytest.mark.parametrize("garment", ["long_sleeve", "pants", "dress", "jumpsuit", "towel"])
def test_one_action_trial_runs_for_each_catalogue_garment(tmp_path, garment):
    setup = SimTrialSetup(garment=garment, difficulty="hard", seed=5)
    result = sim_trial_runner(setup, HeuristicPolicy(), tmp_path / garment, TrialConfig(stop=StopRule(max_actions=1))).run()
    assert result.actions == 1
    record = read_record(tmp_path / garment)
    assert record.start["category"] == garment
    assert all(abs(s["coverage"] - s["coverage_truth"]) < 0.03 for s in record.steps)


def test_trial_on_a_users_outline_file(tmp_path):
    import json

    outline = tmp_path / "apron.json"
    outline.write_text(json.dumps({"name": "apron", "polygon_m": [[0, 0], [0.45, 0], [0.4, 0.5], [0.05, 0.5]]}))
    setup = SimTrialSetup(garment_file=outline, difficulty="easy", seed=1)
    result = sim_trial_runner(setup, HeuristicPolicy(), tmp_path / "t", TrialConfig(stop=StopRule(max_actions=1))).run()
    assert result.actions == 1
    assert read_record(tmp_path / "t").start["garment"] == "apron"


def test_heuristic_alternatives_lie_apart_so_a_refused_best_falls_through_elsewhere():
    from drivers.types import CameraIntrinsics, Frame

    mask = np.zeros((480, 640), bool)
    mask[150:330, 200:440] = True
    mask[150:200, 440:520] = True  # a sleeve sticking out
    intr = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)
    frame = Frame(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), 1.25, np.float32), intr, 0.0)
    decision = HeuristicPolicy().act(frame, mask, k=20)
    pts = np.array([[a.x_px, a.y_px] for a in decision.candidates])
    assert len(pts) == 20 and all(mask[int(y), int(x)] for x, y in pts)
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts)) * 1e9
    assert gaps.min() >= 640 / 40


def test_a_trial_on_a_camera_whose_depth_errs_records_it_and_still_measures_coverage(tmp_path):
    setup = SimTrialSetup(garment="towel", difficulty="easy", seed=3, vertices=200, depth_noise_mm=2.0)
    runner = sim_trial_runner(setup, HeuristicPolicy(), tmp_path / "noisy", TrialConfig(stop=StopRule(max_actions=1)))
    assert runner.camera.depth_noise.rms_m == pytest.approx(0.002)
    assert runner.run().actions == 1
    record = read_record(tmp_path / "noisy")
    assert record.start["depth_noise_mm"] == 2.0
    assert all(abs(s["coverage"] - s["coverage_truth"]) < 0.03 for s in record.steps)
