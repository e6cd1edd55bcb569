"""Imports run one way: robot_app -> trials -> {policies, calibration} -> drivers, and mock_hardware -> drivers.

bench (every benchmark) sits at the top beside robot_app: its command line is `robot-app bench`."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("robot_app", "bench", "trials", "policies", "calibration", "drivers", "mock_hardware")
# What each package may import of the others (itself always).
ALLOWED = {
    "robot_app": set(PACKAGES),
    "bench": set(PACKAGES),
    "trials": {"policies", "calibration", "drivers"},
    "policies": {"calibration", "drivers"},
    "calibration": {"drivers"},
    "drivers": set(),
    "mock_hardware": {"drivers"},
}


def imported_packages(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        else:
            continue
        found |= {name.split(".")[0] for name in names if name.split(".")[0] in PACKAGES}
    return found


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_runs_against_the_arrows(package):
    wrong = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        bad = imported_packages(path) - ALLOWED[package] - {package}
        if bad:
            wrong[str(path.relative_to(ROOT))] = sorted(bad)
    assert not wrong, f"imports against the arrows: {wrong}"
