"""Build a simulated cell from command-line choices."""

from __future__ import annotations

from pathlib import Path

from mock_hardware.cell import SimCell
from mock_hardware.crumple import crumple
from mock_hardware.garments import GarmentOutline, catalogue_outline, load_outline_file
from mock_hardware.physics import DEFAULT_PHYSICS, CellPhysics
from mock_hardware.scene import Appearance, SimCameraConfig


def garment_outline(garment: str, garment_file: Path | None, seed: int | None, camera: SimCameraConfig) -> GarmentOutline:
    if garment_file is not None:
        return load_outline_file(garment_file, max_extent_m=camera.view_extent_m)
    return catalogue_outline(garment, seed=seed)


def make_sim_cell(
    garment: str = "tshirt",
    garment_file: Path | None = None,
    difficulty: str = "hard",
    seed: int = 0,
    vertices: int = 400,
    random_appearance: bool = False,
    camera: SimCameraConfig = SimCameraConfig(),
    physics: CellPhysics = DEFAULT_PHYSICS,
) -> SimCell:
    """A cell whose garment (size drawn from the seed) is crumpled by the seed."""
    outline = garment_outline(garment, garment_file, seed, camera)
    appearance = Appearance.random(seed) if random_appearance else Appearance()
    cell = SimCell(outline, physics=physics, camera=camera, appearance=appearance, target_vertices=vertices)
    crumple(cell, difficulty, seed)
    return cell
