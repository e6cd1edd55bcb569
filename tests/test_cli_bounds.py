"""Counts, sizes and speeds that cannot work are refused by the command line, before anything runs or is written."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from robot_app.cli import app

# (arguments before --out, the option the message must name); OUT is a path in the test's folder.
REFUSED = [
    (["eval", "--scenes", "0"], "--scenes"),
    (["eval", "--workers", "0"], "--workers"),
    (["eval", "--first-seed", "-1"], "--first-seed"),
    (["data", "generate", "--scenes", "0"], "--scenes"),
    (["data", "generate", "--pulls-per-scene", "0"], "--pulls-per-scene"),
    (["data", "generate", "--width", "0"], "--width"),
    (["data", "generate", "--workers", "0"], "--workers"),
    (["data", "expert", "--seeds", "0"], "--seeds"),
    (["data", "expert", "--candidates", "0"], "--candidates"),
    (["calibrate", "board", "--dpi", "0"], "--dpi"),
    (["camera", "background", "--frames", "0"], "--frames"),
    (["run-trial", "--plateau-epsilon", "-1"], "--plateau-epsilon"),
    (["run-trial", "--repeat-radius-px", "-3"], "--repeat-radius-px"),
    (["eval", "--repeat-radius-px", "-3"], "--repeat-radius-px"),
    (["train", "--data", "data/long_sleeve_expert", "--lambda-s", "-5"], "--lambda-s"),
    (["calibrate", "hand-eye", "--auto", "--speed", "2"], "--speed"),  # an arm move faster than a pull's
]


@pytest.mark.parametrize("args, option", REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_impossible_or_unsafe_values_are_refused_before_anything_is_written(tmp_path: Path, args: list[str], option: str) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert option in result.output
    assert not out.exists()


@pytest.mark.parametrize("args", [["bench", "sim", "--samples", "0"], ["calibrate", "hand-eye", "--poses", "4"]])
def test_benchmark_and_wizard_counts_are_refused(args: list[str]) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert args[2] in result.output

