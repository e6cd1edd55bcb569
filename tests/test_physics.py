import mujoco
import numpy as np
import pytest

from bench.tip_grip import follow_fractions
from mock_hardware.cell import SimCell
from mock_hardware.garments import catalogue_outline
from mock_hardware.physics import DEFAULT_PHYSICS, physics_with


def test_physics_with_changes_the_named_fields_and_refuses_unknown_ones():
    physics = physics_with(["friction_cone=elliptic", "impratio=10", "fine_timesteps_s=()"])
    assert (physics.friction_cone, physics.impratio, physics.fine_timesteps_s) == ("elliptic", 10, ())
    assert physics.tip_friction == DEFAULT_PHYSICS.tip_friction
    with pytest.raises(ValueError, match="KEY one of"):
        physics_with(["tip_fricton=2"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        physics_with(["impratio"])
    with pytest.raises(ValueError, match="choose pyramidal or elliptic"):
        physics_with(["friction_cone=round"])
    with pytest.raises(ValueError, match="give 1 or more"):
        physics_with(["impratio=0.5"])


def test_todays_cell_keeps_pyramidal_cones_and_a_change_reaches_the_model():
    outline = catalogue_outline("towel")
    today = SimCell(outline).model.opt
    assert (today.cone, today.impratio) == (mujoco.mjtCone.mjCONE_PYRAMIDAL, 1.0)
    changed = SimCell(outline, physics=physics_with(["friction_cone=elliptic", "impratio=10"])).model.opt
    assert (changed.cone, changed.impratio) == (mujoco.mjtCone.mjCONE_ELLIPTIC, 10.0)


def test_elliptic_cones_let_the_tip_drag_the_flat_layer_it_presses():
    """The defect bench/tip_grip.py measures: under pyramidal cones the tip slides over one flat layer."""
    outline = catalogue_outline("towel")
    starts = np.array([-0.005, 0.01])
    pyramidal = follow_fractions(SimCell(outline), starts, 0.05)
    elliptic = follow_fractions(SimCell(outline, physics=physics_with(["friction_cone=elliptic", "impratio=10"])),
                                starts, 0.05)
    for (soft, _, slid_soft), (stiff, _, slid_stiff) in zip(pyramidal, elliptic):
        assert slid_soft > 0.03 and slid_stiff > 0.03  # both pressed and slid
        assert stiff > soft + 0.2
