"""``robot-app arm``: the UR arm."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import typer

arm_app = typer.Typer(help="The UR arm.", no_args_is_help=True)
@arm_app.command("check")
def arm_check(
    ip: Annotated[str, typer.Option(help="Robot IP, or 'sim' for the RTDE stand-in on the simulated cell.")],
    model: Annotated[str, typer.Option(help="ur3e, ur5e, ur10e or ur16e.")] = "ur5e",
) -> None:
    """Connect, read pose, joints and forces, report; never moves the arm."""
    from drivers.ur_arm import URArm, URConfig

    if ip == "sim":
        from mock_hardware.cell import SimCell
        from mock_hardware.garments import catalogue_outline
        from mock_hardware.ur_standin import SimRTDE, standin_clock, standin_config, standin_interfaces

        standin = SimRTDE(SimCell(catalogue_outline("towel")))
        arm = URArm(standin_config(), standin_interfaces(standin), clock=standin_clock(standin))
    else:
        arm = URArm(URConfig(ip=ip, model=model))
    with arm:
        T = arm.tcp_pose()
        q = arm.joint_positions()
        f = arm.tcp_force()
        state = arm.stop_state() or "normal"
    typer.echo(f"connected to {arm.identity}: safety {state}")
    typer.echo(f"TCP position (base) {T[0, 3]:+.4f} {T[1, 3]:+.4f} {T[2, 3]:+.4f} m")
    typer.echo("joints (deg) " + " ".join(f"{np.rad2deg(v):+8.2f}" for v in q))
    typer.echo(f"TCP force {f[0]:+.2f} {f[1]:+.2f} {f[2]:+.2f} N")
    fk = arm.kinematics.fk(q)
    typer.echo(f"FK of the joints vs the reported TCP: {np.linalg.norm(fk[:3, 3] - T[:3, 3]) * 1000:.2f} mm")
