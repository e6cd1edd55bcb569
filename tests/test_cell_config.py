"""The real cell's TOML: what it names, and the errors for what it gets wrong."""

import pytest

from drivers.errors import ConfigError
from robot_app.cell_config import RealCellConfig

GOOD = """
[camera]
serial = "123456789012"
fps = 15
[arm]
ip = "10.0.0.2"
model = "ur10e"
press_force_n = 4.0
workspace_lo = [-0.4, -0.8, 0.0]
workspace_hi = [0.4, -0.3, 0.3]
[calibration]
file = "cal/calibration.json"
[segmentation]
background = "background.npz"
"""


def test_a_cell_config_names_camera_arm_calibration_and_background(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text(GOOD)
    cell = RealCellConfig.load(path)
    assert cell.calibration_file == tmp_path / "cal" / "calibration.json"
    assert cell.background_file == tmp_path / "background.npz"
    assert cell.camera_config().serial == "123456789012" and cell.camera_config().fps == 15
    arm = cell.arm_config()
    assert (arm.ip, arm.model, arm.press_force_n) == ("10.0.0.2", "ur10e", 4.0)
    assert arm.workspace.lo == (-0.4, -0.8, 0.0) and arm.workspace.hi == (0.4, -0.3, 0.3)


@pytest.mark.parametrize(
    "text, words",
    [
        (GOOD.replace("[segmentation]", "[segmentatio]"), r"no \[segmentation\] section"),
        (GOOD.replace('ip = "10.0.0.2"', 'ip = "10.0.0.2"\npress_forse_n = 3'), "unknown keys press_forse_n"),
        (GOOD.replace("workspace_hi = [0.4, -0.3, 0.3]", ""), "both workspace_lo and workspace_hi"),
        (GOOD.replace("[arm]", "[arm"), "not valid TOML"),
    ],
)
def test_cell_config_mistakes_are_named(tmp_path, text, words):
    path = tmp_path / "cell.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=words):
        cell = RealCellConfig.load(path)
        cell.camera_config()
        cell.arm_config()


def test_a_missing_cell_config_says_so(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        RealCellConfig.load(tmp_path / "cell.toml")
