"""The ``robot-app`` command line: the sub-apps and commands, each in its own module."""

from __future__ import annotations

import sys

import typer

from drivers.errors import JobInterrupted, RobotAppError, TrialInterrupted
from robot_app.ablation_cli import ablation_app
from robot_app.arm_cli import arm_app
from robot_app.bench_cli import bench_app
from robot_app.calibrate_cli import calibrate_app
from robot_app.camera_cli import camera_app
from robot_app.data_cli import data_app
from robot_app.eval_cli import compare_cmd, eval_cmd
from robot_app.sim_cli import sim_app
from robot_app.train_cli import export_checkpoint, train_cmd
from robot_app.trial_cli import replay, run_trial

app = typer.Typer(
    help="Garment smoothing with a single rubber tip (action-field method).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
for sub_app, name in ((sim_app, "sim"), (bench_app, "bench"), (data_app, "data"), (camera_app, "camera"),
                      (arm_app, "arm"), (calibrate_app, "calibrate"), (ablation_app, "ablation")):
    app.add_typer(sub_app, name=name)
for command, name in ((run_trial, "run-trial"), (replay, "replay"), (eval_cmd, "eval"), (compare_cmd, "compare"),
                      (train_cmd, "train"),
                      (export_checkpoint, "export-checkpoint")):
    app.command(name)(command)

__all__ = ["app", "main"]


def main() -> None:
    try:
        app()
    except JobInterrupted as exc:
        typer.echo(f"stopped by {exc}", err=True)
        sys.exit(exc.exit_code)
    except TrialInterrupted as exc:
        typer.echo(f"stopped by {exc}; the arm was sent to its safe state and the record closed", err=True)
        sys.exit(143)
    except RobotAppError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted; the arm was sent to its safe state and the record closed", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
