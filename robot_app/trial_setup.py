"""Wire a trial from command-line choices: cell, policy, segmenter, mapper."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

from calibration.table_mapping import TableMapper
from drivers.errors import ConfigError
from policies.base import Policy
from policies.targets import TargetPose
from policies.registry import make_policy as registry_make_policy, policy_kind, policy_names
from trials.runner import TrialConfig, TrialRunner
from trials.segmentation import BACKGROUND_CAPTURES, Background, segment

POLICIES = policy_names()


def make_policy(name: str, seed: int = 0, checkpoint: Path | None = None, backend: str = "torch",
                task: str = "smooth", length_scale: float = 1.0) -> Policy:
    """A policy by name (policies/registry.py); the oracle waits for a simulated cell (runner_on_cell binds it)."""
    if policy_kind(name).simulated_only:
        from robot_app.oracle import EXPECTED_GAIN_NUDGES, OracleConfig, OracleRequest

        nudges = EXPECTED_GAIN_NUDGES if name == "oracle_expected" else 0
        return OracleRequest(OracleConfig(seed=seed, nudges=nudges), str(checkpoint) if checkpoint else None, name)
    return registry_make_policy(name, seed, checkpoint, backend, task, length_scale)


@dataclass
class SimTrialSetup:
    garment: str = "tshirt"
    garment_file: Path | None = None
    difficulty: str = "hard"
    seed: int = 0
    vertices: int = 400
    random_appearance: bool = False
    arm: str = "sim"  # "sim": the cell's own tip; "ur-sim": the UR driver through the RTDE stand-in
    # The flat area coverage divides by; None: the simulated garment's own.
    flat_area_m2: float | None = None
    # Faults the ur_rtde stand-in injects ("protective-stop@3", ...; mock_hardware/ur_standin.py FAULTS).
    inject: tuple[str, ...] = ()
    # Alignment: "align" pulls the garment into a target, the paper's pose unless one is named.
    task: str = "smooth"
    target_pose: TargetPose | None = None
    target_mask_file: Path | None = None
    # The simulated camera's RMS depth error at the table, millimetres (mock_hardware/depth_noise.py); 0: exact.
    depth_noise_mm: float = 0.0


def default_trial_folder(root: Path, label: str, seed: int) -> Path:
    return Path(root) / f"{time.strftime('%Y%m%d-%H%M%S')}_{label}_seed{seed}"


def precheck_sim_alignment(setup: SimTrialSetup) -> None:
    """Refuse a target that cannot be used before a garment is crumpled (seconds of physics)."""
    if setup.task == "smooth" and setup.target_pose is None and setup.target_mask_file is None:
        return
    from mock_hardware.scene import SimCameraConfig
    from robot_app.sim_setup import garment_outline

    camera = SimCameraConfig()
    outline = garment_outline(setup.garment, setup.garment_file, setup.seed, camera)
    T_base_camera = camera.T_world_camera()
    if setup.arm == "ur-sim":
        import numpy as np

        from mock_hardware.ur_standin import T_WORLD_BASE

        T_base_camera = np.linalg.inv(T_WORLD_BASE) @ T_base_camera
    alignment_target(setup, outline, camera.intrinsics(), T_base_camera, setup.flat_area_m2 or outline.area_m2,
                     camera.height_m)


def sim_trial_runner(setup: SimTrialSetup, policy: Policy, folder: Path, config: TrialConfig, echo=print) -> TrialRunner:
    from robot_app.sim_setup import make_sim_cell

    precheck_sim_alignment(setup)
    cell = make_sim_cell(setup.garment, setup.garment_file, setup.difficulty, setup.seed, setup.vertices, setup.random_appearance)
    return runner_on_cell(cell, setup, policy, folder, config, echo)


def runner_on_cell(cell, setup: SimTrialSetup, policy: Policy, folder: Path, config: TrialConfig, echo=print) -> TrialRunner:
    """A trial on a cell already in its start state (evaluation restores one state for every policy)."""
    from mock_hardware.depth_noise import DepthNoise
    from mock_hardware.drivers import MockArm, MockCamera

    noise = (DepthNoise(setup.depth_noise_mm / 1000, reference_distance_m=cell.camera.height_m, seed=setup.seed)
             if setup.depth_noise_mm > 0 else None)
    camera = MockCamera(cell, depth_noise=noise)
    camera.connect()
    # With depth error, the background as `robot-app camera background` takes it on the real camera.
    captures = BACKGROUND_CAPTURES if noise else 1
    background = Background.from_frames([camera.capture_background() for _ in range(captures)])
    from robot_app.oracle import OracleRequest

    if setup.inject and setup.arm != "ur-sim":
        raise ConfigError("--inject needs --arm ur-sim: the faults are those of the UR driver's RTDE stand-in")
    if isinstance(policy, OracleRequest):
        if setup.arm != "sim":
            raise ConfigError("the oracle executes with the simulated cell's own tip; use --arm sim with --policy oracle")
        T_base_camera = camera.T_base_camera
        policy, arm = policy.bind(cell, TableMapper(camera.intrinsics, T_base_camera), config.press_force_n,
                                  task=setup.task, true_mask=camera.ground_truth_mask)
    elif setup.arm == "sim":
        arm = MockArm(cell)
        T_base_camera = camera.T_base_camera
    elif setup.arm == "ur-sim":
        import numpy as np

        from drivers.ur_arm import URArm
        from mock_hardware.ur_standin import (T_WORLD_BASE, SimRTDE, parse_faults, standin_clock, standin_config,
                                              standin_interfaces)

        rtde = SimRTDE(cell, parse_faults(list(setup.inject)))
        arm = URArm(standin_config(press_force_n=config.press_force_n), standin_interfaces(rtde), clock=standin_clock(rtde))
        arm.standin = rtde  # what the test of a fault reads back: force mode, tip height
        T_base_camera = np.linalg.inv(T_WORLD_BASE) @ camera.T_base_camera
    else:
        raise ConfigError(f"unknown arm {setup.arm!r} for the simulated cell; choose sim or ur-sim")
    flat_area_m2 = setup.flat_area_m2 or cell.flat_area_m2
    target, target_meta = alignment_target(setup, cell.outline, camera.intrinsics, T_base_camera, flat_area_m2,
                                           cell.camera.height_m)
    arm.connect()
    mapper = TableMapper(camera.intrinsics, T_base_camera)
    metadata = {
        "cell": "sim", "garment": cell.outline.name, "category": cell.outline.category,
        "difficulty": setup.difficulty, "seed": setup.seed, "vertices": len(cell.vertices), "arm_driver": setup.arm,
        "task": setup.task, **target_meta,
        **({"depth_noise_mm": setup.depth_noise_mm} if setup.depth_noise_mm else {}),
    }
    return TrialRunner(
        camera, arm, policy, lambda frame: segment(frame, background), mapper, flat_area_m2, folder,
        config, metadata, truth_coverage=cell.coverage, echo=echo, target_mask=target,
    )


def alignment_target(setup: SimTrialSetup, outline, intrinsics, T_base_camera, flat_area_m2: float,
                     camera_height_m: float, table_z_m: float = 0.0):
    """The target mask of an alignment trial (None for smoothing) and what the record says of it.

    Checked before anything moves: a pose must keep the garment in view, a mask must be the camera's size,
    binary, and about the garment's flat area.
    """
    from policies.targets import check_pose_fits, load_target_mask, paper_pose, target_mask
    from trials.coverage import flat_area_px

    if setup.task == "smooth":
        if setup.target_pose is not None or setup.target_mask_file is not None:
            raise ConfigError("--target-pose and --target-mask are for alignment: add --task align")
        return None, {}
    if setup.target_pose is not None and setup.target_mask_file is not None:
        raise ConfigError("give --target-pose or --target-mask, not both")
    if setup.target_mask_file is not None:
        area_px = flat_area_px(flat_area_m2, intrinsics, camera_height_m)
        mask = load_target_mask(setup.target_mask_file, intrinsics.width, intrinsics.height, area_px)
        return mask, {"target": {"mask_file": str(setup.target_mask_file), "pixels": int(mask.sum())}}
    pose = paper_pose(intrinsics, T_base_camera, table_z_m)
    if setup.target_pose is not None:
        # The paper's pose is the task's definition even where a long garment's sleeves reach the view's edge.
        pose = replace(setup.target_pose, z_m=table_z_m)
        check_pose_fits(outline, intrinsics, T_base_camera, pose)
    mask = target_mask(outline, intrinsics, T_base_camera, pose)
    return mask, {"target": {"x_m": pose.x_m, "y_m": pose.y_m, "yaw_deg": pose.yaw_deg,
                             "paper_pose": setup.target_pose is None}}
