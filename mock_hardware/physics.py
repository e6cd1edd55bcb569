"""Every physical parameter of the simulated cell, with the reason for it.

Values were probed with MuJoCo 4.0.1 on a 2-core machine; see
``bench/bench_sim.py`` for the timings they give. Change them here only.
"""

from __future__ import annotations

import ast
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace


@dataclass(frozen=True)
class CellPhysics:
    # --- integration -------------------------------------------------------
    # Flex elasticity is refused under the implicit integrators and PGS is
    # refused with flex. Semi-implicit Euler diverges within 30 ms of lifting
    # a vertex of a 400-vertex garment at any timestep from 2 to 6 ms (its
    # elastic forces are explicit on ~0.1 g vertices); "discrete" stays
    # stable at 4-8 ms. 6 ms balances speed against contact stiffness.
    timestep_s: float = 0.006
    # A pull or a crumple that ends with layers of the garment through each
    # other, cloth sunk into the table, or a blown-up solver, is run again
    # from its start at these steps in turn (mock_hardware/refine.py). At
    # 6 ms the tip pressing two layers against the table pushed one through
    # the other in 5 and 8 of 48 random pulls on hard tshirts and
    # long-sleeves, at 4 ms in 0 and 2, at 3 ms in none, nor did any blow up
    # (bench/self_crossings.py --pull-timestep); a step costs the
    # same at any size, so 3 ms throughout would double the cost of a pull.
    fine_timesteps_s: tuple[float, ...] = (0.003, 0.0015)
    integrator: str = "discrete"
    solver: str = "CG"
    solver_iterations: int = 20
    solver_tolerance: float = 1e-5
    # MuJoCo's contact softness scales with the effective mass at a contact,
    # and a cloth vertex weighs 0.1 g: under pyramidal cones friction on the
    # cloth is soft, and a tip pressing 3 N on one flat layer slides over it
    # (the cloth under it follows 16-68 % of the slide, bench/tip_grip.py).
    # Elliptic cones with impratio > 1 make friction stiffer than the normal
    # direction. Physics version 3 runs pyramidal at 1; see docs/simulation.md.
    friction_cone: str = "pyramidal"
    impratio: float = 1.0

    # --- garment -----------------------------------------------------------
    # Light cotton jersey is about 150 g/m^2; the mass follows the area.
    areal_density_kg_m2: float = 0.15
    # Membrane/bending stiffness of a thin knit: soft enough to fold under
    # its own weight, stiff enough that a pull drags rather than stretches.
    young_pa: float = 5.0e3
    poisson: float = 0.2
    thickness_m: float = 1.0e-3
    # Collision half-thickness of the sheet: keeps layers apart and gives
    # stacked layers a visible height in the depth image. Elements of the
    # flat mesh that share no vertex must stay more than two radii apart or
    # the sheet pushes itself apart at rest (mesh.py keeps them >= 12 mm at
    # the default size; a finer mesh gets a smaller radius, see
    # ``flex_radius_for``). A thicker sheet stops more layers passing
    # through each other (without air drag 10 of 12 hard crumples stayed
    # clean at 5 mm, 4 of 12 at 3 mm; with it 12 of 12 at 3 mm), but the tip,
    # which meets the table, then squeezes it out from under itself: 4 and
    # 5 mm blew the contact solver up in 1-2 of 6 inward pulls on a flat
    # towel or tshirt; 3 mm in none of 12.
    flex_radius_m: float = 0.003
    elastic_damping: float = 1.0e-2
    # Which elastic terms the flex computes ("both", "bend", "stretch").
    # Bending of a thin knit is negligible at this scale while it doubles
    # the cost of a step (4.7 vs 6.7+ ms on 400 vertices), so stretch only.
    elastic2d: str = "stretch"
    # Edges as equality constraints (inextensible, solved implicitly).
    edge_equality: bool = False
    # Air drag (linear, per unit of cloth area). A flat sheet of 150 g/m^2
    # cotton falls at about 1.4 m/s in air, terminal speed m g / c. Without
    # drag a dropped garment hit the table at 2-4 m/s and its top layers
    # moved 12-24 mm a step, through the layer below (6 of 8 hard tshirts).
    air_drag_kg_s_m2: float = 1.05
    # Cloth-cloth friction of cotton on cotton.
    cloth_friction: float = 0.4

    # --- table -------------------------------------------------------------
    # Cloth on a laminate table. At 0.1 a pull slides the whole garment and
    # smooths nothing; at 0.2 the far side stays while the near side moves.
    table_friction: float = 0.2

    # --- tip ---------------------------------------------------------------
    # A rubber tip grips fabric (the method relies on tip-cloth >> cloth-table).
    tip_friction: float = 1.5
    tip_radius_m: float = 0.01
    tip_mass_kg: float = 0.2
    # Position servo of the slide joints (a UR in position control is very stiff).
    tip_kp: float = 2000.0
    tip_kv: float = 120.0

    # --- contacts ----------------------------------------------------------
    # Stiff contacts, so a press is carried by the cloth lying on the table
    # rather than the tip sinking through it. The time constant is clamped
    # by MuJoCo to 2 timesteps; 0.012 is that limit at 6 ms.
    contact_solref_s: float = 0.012
    contact_solimp: tuple[float, float, float] = (0.99, 0.99, 0.001)

    # The cloth-table contact carries the press and the weight of piled
    # layers. MuJoCo's contact stiffness scales with the effective mass at
    # the contact (0.1 g at a cloth vertex): at the 12 ms floor that refsafe
    # imposes, a vertex under a pile sits 5 mm into the table (-5.5 mm
    # seen); at 6 ms it rests on the table.
    table_solref_s: float = 0.006
    # The tip presses the cloth against the table; at the 12 ms floor it
    # pinches the fabric between itself and the table and drags it by
    # friction (stiffer, it rides the top layer and the pulls gain less).
    tip_solref_s: float = 0.012
    tip_touches_table: bool = True
    refsafe: bool = False

    # --- grasping during crumpling ------------------------------------------
    grasp_solref_s: float = 0.02

    def __post_init__(self) -> None:
        if self.friction_cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"friction_cone {self.friction_cone!r}: choose pyramidal or elliptic")
        if not self.impratio >= 1.0:
            raise ValueError(f"impratio {self.impratio}: give 1 or more (friction at least as stiff as the normal)")

    def garment_mass_kg(self, area_m2: float) -> float:
        return self.areal_density_kg_m2 * area_m2

    def flex_radius_for(self, min_element_separation_m: float) -> float:
        """The flex radius for a mesh whose non-adjacent elements lie this far apart when flat.

        Two radii plus a fifth to spare must fit between them, or the flat
        sheet is in self-contact at rest and jitters.
        """
        return min(self.flex_radius_m, min_element_separation_m / (2 * FLAT_CONTACT_SPARE))


# The version of the simulated cell's physics and meshes that made a result:
# 1 (Triangle's quality meshes, no air drag, pointed crotches), 2 (even
# meshes, air drag, a crotch gap in trousers), 3 (pulls and crumples that end
# unphysically run again at finer steps, refine.py). Stores, checkpoints and
# evaluation folders record it as `physics_version`, and refuse to mix versions.
PHYSICS_VERSION = 3

# Flat, non-adjacent elements must lie this many collision thicknesses apart.
FLAT_CONTACT_SPARE = 1.2

DEFAULT_PHYSICS = CellPhysics()


def physics_with(changes: Sequence[str]) -> CellPhysics:
    """Today's physics with ``KEY=VALUE`` changes (Python literals), for benchmarks that try other values."""
    known = {f.name for f in fields(CellPhysics)}
    parsed = {}
    for item in changes:
        key, sep, value = item.partition("=")
        if not sep or key not in known:
            raise ValueError(f"physics change {item!r}: give KEY=VALUE with KEY one of {', '.join(sorted(known))}")
        try:
            parsed[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            parsed[key] = value  # a bare word, e.g. friction_cone=elliptic
    return replace(DEFAULT_PHYSICS, **parsed)
