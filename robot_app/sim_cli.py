"""``robot-app sim``: look at simulated scenes and try pulls."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from robot_app.cli_options import (
    DifficultyOpt,
    GarmentFileOpt,
    GarmentOpt,
    SeedOpt,
    VerticesOpt,
    _cell,
)

sim_app = typer.Typer(help="The simulated cell (MuJoCo): look at scenes, try pulls.", no_args_is_help=True)
@sim_app.command("show")
def sim_show(
    garment: GarmentOpt = "tshirt",
    garment_file: GarmentFileOpt = None,
    difficulty: DifficultyOpt = "hard",
    seed: SeedOpt = 0,
    vertices: VerticesOpt = 400,
    random_appearance: Annotated[bool, typer.Option(help="Draw colours, pattern and light from the seed.")] = False,
    out: Annotated[Path, typer.Option(help="PNG to write: RGB | depth | mask.")] = Path("scene.png"),
) -> None:
    """Render a (crumpled) garment on the simulated cell and print its coverage."""
    from mock_hardware.drivers import MockCamera
    from robot_app.views import frame_panel, save_rgb
    from trials.coverage import mask_coverage

    cell = _cell(garment, garment_file, difficulty, seed, vertices, random_appearance)
    with MockCamera(cell) as camera:
        frame = camera.capture()
        mask = camera.ground_truth_mask()
    state_cov = cell.coverage()
    image_cov = mask_coverage(mask, cell.flat_area_m2, frame.depth_m, frame.intrinsics)
    caption = f"{cell.outline.name} {difficulty} seed {seed}: coverage {state_cov:.3f}"
    save_rgb(out, frame_panel(frame, mask, caption))
    typer.echo(f"garment {cell.outline.name} ({len(cell.vertices)} vertices), {difficulty}, seed {seed}")
    typer.echo(f"coverage (simulator state) {state_cov:.3f}")
    typer.echo(f"coverage (image mask)      {image_cov:.3f}")
    typer.echo(f"wrote {out}")


@sim_app.command("pull")
def sim_pull_cmd(
    x: Annotated[float, typer.Option(help="Start pixel column.")],
    y: Annotated[float, typer.Option(help="Start pixel row.")],
    theta: Annotated[float, typer.Option(help="Direction in the image, degrees from +x towards +y.")],
    distance: Annotated[float, typer.Option(help="Pull length on the table, metres.")],
    garment: GarmentOpt = "tshirt",
    garment_file: GarmentFileOpt = None,
    difficulty: DifficultyOpt = "hard",
    seed: SeedOpt = 0,
    vertices: VerticesOpt = 400,
    press_force: Annotated[float, typer.Option(help="Press force, newtons.")] = 3.0,
    out: Annotated[Path, typer.Option(help="PNG to write: before | after.")] = Path("pull.png"),
) -> None:
    """Apply one pull on the simulated cell; save before/after and the coverage change."""
    from calibration.table_mapping import image_direction_to_table
    from drivers.types import PullCommand
    from mock_hardware.drivers import MockArm, MockCamera
    from robot_app.views import draw_pull, save_rgb

    cell = _cell(garment, garment_file, difficulty, seed, vertices, False)
    with MockCamera(cell) as camera, MockArm(cell) as arm:
        before = camera.capture()
        theta_rad = np.deg2rad(theta)
        start, direction, _ = image_direction_to_table(x, y, theta_rad, 1.0, before.intrinsics, camera.T_base_camera)
        cov0 = cell.coverage()
        result = arm.pull(PullCommand(start, direction, distance, press_force))
        after = camera.capture()
    cov1 = cell.coverage()
    distance_px = distance * before.intrinsics.fx / cell.camera.height_m
    save_rgb(out, np.concatenate([draw_pull(before.rgb, x, y, theta_rad, distance_px), after.rgb], axis=1))
    typer.echo(f"start ({start[0]:+.3f}, {start[1]:+.3f}) m, direction {theta:.1f} deg, {distance:.3f} m")
    typer.echo(
        f"contact {'yes' if result.contact_made else 'no'}, slid {result.distance_slid_m:.3f} m, "
        f"press force median {np.median(result.force_n) if result.force_n.size else 0:.2f} N, max {result.max_force_n:.2f} N"
    )
    if result.stop_reason:
        # Either why the pull stopped early or how it was changed (e.g. shortened).
        typer.echo(f"note: {result.stop_reason}")
    typer.echo(f"coverage {cov0:.3f} -> {cov1:.3f} ({cov1 - cov0:+.3f})")
    typer.echo(f"wrote {out}")
