"""Wire a trial from command-line choices: cell, policy, segmenter, mapper."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from calibration.table_mapping import TableMapper
from drivers.errors import ConfigError
from policies.base import Policy
from policies.registry import make_policy as registry_make_policy, policy_kind, policy_names
from trials.runner import TrialConfig, TrialRunner
from trials.segmentation import Background, segment

POLICIES = policy_names()


def make_policy(name: str, seed: int = 0, checkpoint: Path | None = None, backend: str = "torch") -> Policy:
    """A policy by name (policies/registry.py); the oracle waits for a simulated cell (runner_on_cell binds it)."""
    if policy_kind(name).simulated_only:
        from robot_app.oracle import OracleConfig, OracleRequest

        return OracleRequest(OracleConfig(seed=seed), str(checkpoint) if checkpoint else None)
    return registry_make_policy(name, seed, checkpoint, backend)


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


def default_trial_folder(root: Path, label: str, seed: int) -> Path:
    return Path(root) / f"{time.strftime('%Y%m%d-%H%M%S')}_{label}_seed{seed}"


def sim_trial_runner(setup: SimTrialSetup, policy: Policy, folder: Path, config: TrialConfig, echo=print) -> TrialRunner:
    from robot_app.sim_setup import make_sim_cell

    cell = make_sim_cell(setup.garment, setup.garment_file, setup.difficulty, setup.seed, setup.vertices, setup.random_appearance)
    return runner_on_cell(cell, setup, policy, folder, config, echo)


def runner_on_cell(cell, setup: SimTrialSetup, policy: Policy, folder: Path, config: TrialConfig, echo=print) -> TrialRunner:
    """A trial on a cell already in its start state (evaluation restores one state for every policy)."""
    from mock_hardware.drivers import MockArm, MockCamera

    camera = MockCamera(cell)
    camera.connect()
    background = Background.from_frame(camera.capture_background())
    from robot_app.oracle import OracleRequest

    if setup.inject and setup.arm != "ur-sim":
        raise ConfigError("--inject needs --arm ur-sim: the faults are those of the UR driver's RTDE stand-in")
    if isinstance(policy, OracleRequest):
        if setup.arm != "sim":
            raise ConfigError("the oracle executes with the simulated cell's own tip; use --arm sim with --policy oracle")
        T_base_camera = camera.T_base_camera
        policy, arm = policy.bind(cell, TableMapper(camera.intrinsics, T_base_camera), config.press_force_n)
    elif setup.arm == "sim":
        arm = MockArm(cell)
        T_base_camera = camera.T_base_camera
    elif setup.arm == "ur-sim":
        import numpy as np

        from drivers.ur_arm import URArm
        from mock_hardware.ur_standin import T_WORLD_BASE, SimRTDE, parse_faults, standin_config, standin_interfaces

        rtde = SimRTDE(cell, parse_faults(list(setup.inject)))
        arm = URArm(standin_config(press_force_n=config.press_force_n), standin_interfaces(rtde))
        arm.standin = rtde  # what the test of a fault reads back: force mode, tip height
        T_base_camera = np.linalg.inv(T_WORLD_BASE) @ camera.T_base_camera
    else:
        raise ConfigError(f"unknown arm {setup.arm!r} for the simulated cell; choose sim or ur-sim")
    arm.connect()
    mapper = TableMapper(camera.intrinsics, T_base_camera)
    metadata = {
        "cell": "sim", "garment": cell.outline.name, "category": cell.outline.category,
        "difficulty": setup.difficulty, "seed": setup.seed, "vertices": len(cell.vertices), "arm_driver": setup.arm,
    }
    return TrialRunner(
        camera, arm, policy, lambda frame: segment(frame, background), mapper, setup.flat_area_m2 or cell.flat_area_m2, folder,
        config, metadata, truth_coverage=cell.coverage, echo=echo,
    )
