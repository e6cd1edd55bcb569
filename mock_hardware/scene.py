"""The MJCF of the simulated cell: table, garment flex, rubber tip, camera."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.types import CameraIntrinsics
from mock_hardware.mesh import GarmentMesh
from mock_hardware.physics import CellPhysics

TABLE_SIZE_M = (1.3, 1.0)  # the part of the table the camera sees
# Where the tip waits between pulls: beside the table, out of the view.
TIP_CLEAR_XYZ = (0.0, 0.75, 0.35)


@dataclass(frozen=True)
class SimCameraConfig:
    """A top-down camera like a RealSense D435 colour stream at 640x480.

    The D435 colour imager gives fx = fy ~ 615 px at 640x480; mounted
    1.25 m above the table it sees 1.30 x 0.98 m.
    """

    width: int = 640
    height: int = 480
    focal_px: float = 615.0
    height_m: float = 1.25

    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(
            self.width, self.height, self.focal_px, self.focal_px, (self.width - 1) / 2, (self.height - 1) / 2
        )

    @property
    def view_extent_m(self) -> tuple[float, float]:
        """Width and height of the table area in view."""
        return (self.width / self.focal_px * self.height_m, self.height / self.focal_px * self.height_m)

    @property
    def fovy_deg(self) -> float:
        return float(np.rad2deg(2 * np.arctan(self.height / 2 / self.focal_px)))

    def T_world_camera(self) -> np.ndarray:
        """Optical frame (OpenCV: x right, y down, z forward) in the world.

        The camera looks straight down; image +x is world +x and image +y
        is world -y.
        """
        T = np.eye(4)
        T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        T[2, 3] = self.height_m
        return T


@dataclass(frozen=True)
class Appearance:
    garment_rgb: tuple[float, float, float] = (0.20, 0.35, 0.75)
    garment_pattern: str = "none"  # "none", "stripes" or "checker"
    pattern_rgb: tuple[float, float, float] = (0.9, 0.9, 0.9)
    table_rgb: tuple[float, float, float] = (0.80, 0.78, 0.74)
    light_intensity: float = 0.8
    light_offset_m: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def random(cls, seed: int) -> "Appearance":
        """Colours, pattern and light drawn from a seed, for training images."""
        rng = np.random.default_rng(seed)
        garment = tuple(float(v) for v in rng.uniform(0.05, 0.95, 3))
        # Keep the table distinct in brightness from the garment so that a
        # real segmenter could separate them too.
        g_lum = float(np.mean(garment))
        base = rng.uniform(0.55, 0.9) if g_lum < 0.5 else rng.uniform(0.1, 0.35)
        table = tuple(float(np.clip(base + v, 0, 1)) for v in rng.uniform(-0.06, 0.06, 3))
        return cls(
            garment_rgb=garment,  # type: ignore[arg-type]
            garment_pattern=str(rng.choice(["none", "stripes", "checker"])),
            pattern_rgb=tuple(float(v) for v in rng.uniform(0.0, 1.0, 3)),  # type: ignore[arg-type]
            table_rgb=table,  # type: ignore[arg-type]
            light_intensity=float(rng.uniform(0.55, 1.0)),
            light_offset_m=tuple(float(v) for v in rng.uniform(-0.4, 0.4, 2)),  # type: ignore[arg-type]
        )


def _fmt(values: np.ndarray | tuple | list) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def _texture_xml(appearance: Appearance) -> tuple[str, str]:
    if appearance.garment_pattern == "none":
        return "", ""
    # A checker 2 texels high and 64 wide, stretched over the garment, reads as stripes.
    height = 2 if appearance.garment_pattern == "stripes" else 64
    tex = (
        f'<texture name="garment_tex" type="2d" builtin="checker" width="64" height="{height}" '
        f'rgb1="{_fmt(appearance.garment_rgb)}" rgb2="{_fmt(appearance.pattern_rgb)}"/>'
    )
    mat = '<material name="garment_mat" texture="garment_tex" texrepeat="1 1" specular="0.05"/>'
    return tex, mat


def build_cell_xml(
    mesh: GarmentMesh,
    physics: CellPhysics,
    camera: SimCameraConfig,
    appearance: Appearance = Appearance(),
) -> str:
    """MJCF text of the cell with the garment lying flat at the origin."""
    p = physics
    z0 = p.flex_radius_m + 0.001
    points = np.column_stack([mesh.vertices_m, np.full(len(mesh.vertices_m), z0)])
    solref = f"{p.contact_solref_s} 1"
    solimp = _fmt(p.contact_solimp)
    table_solref = f"{p.table_solref_s} 1"
    tip_solref = f"{p.tip_solref_s} 1"
    tip_contype = 3 if p.tip_touches_table else 2
    tex, mat = _texture_xml(appearance)
    if mat:
        # Texture coordinates: 8 repeats per metre of fabric.
        texcoord = f'texcoord="{_fmt(mesh.vertices_m * 8.0)}"'
        material = 'material="garment_mat"'
    else:
        texcoord, material = "", ""
    lx, ly = appearance.light_offset_m
    li = appearance.light_intensity
    cam_fovy = camera.fovy_deg
    tx, ty, tz = TIP_CLEAR_XYZ
    edge = '<edge equality="true"/>' if p.edge_equality else ""
    return f"""
<mujoco model="robot_app_cell">
  <compiler autolimits="true"/>
  <option timestep="{p.timestep_s}" integrator="{p.integrator}" solver="{p.solver}"
          iterations="{p.solver_iterations}" tolerance="{p.solver_tolerance}"
          cone="{p.friction_cone}" impratio="{p.impratio}">
    <flag refsafe="{'enable' if p.refsafe else 'disable'}"/>
  </option>
  <size memory="256M"/>
  <visual>
    <global offwidth="{max(camera.width, 640)}" offheight="{max(camera.height, 480)}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.2 0.2 0.2" specular="0 0 0"/>
    <quality shadowsize="2048"/>
  </visual>
  <asset>
    {tex}
    {mat}
    <material name="table_mat" rgba="{_fmt(appearance.table_rgb)} 1" specular="0.1"/>
  </asset>
  <worldbody>
    <light name="ceiling" pos="{lx} {ly} 2.0" dir="{-lx / 2} {-ly / 2} -2.0" directional="false"
           diffuse="{li} {li} {li}" specular="0.1 0.1 0.1" castshadow="false"/>
    <camera name="overhead" pos="0 0 {camera.height_m}" xyaxes="1 0 0 0 1 0" fovy="{cam_fovy:.6f}"/>
    <geom name="table" type="plane" size="{TABLE_SIZE_M[0]} {TABLE_SIZE_M[1]} 0.01" material="table_mat"
          friction="{p.table_friction} 0.005 0.0001" priority="1" solref="{table_solref}" contype="1" conaffinity="1" solimp="{solimp}"/>
    <flexcomp name="garment" type="direct" dim="2" radius="{p.flex_radius_m}"
              mass="{p.garment_mass_kg(mesh.area_m2):.6g}" rgba="{_fmt(appearance.garment_rgb)} 1" {material}
              point="{_fmt(points)}" element="{_fmt(mesh.triangles)}" {texcoord}>
      <contact selfcollide="auto" condim="3" contype="3" conaffinity="3" friction="{p.cloth_friction} 0.005 0.0001"
               solref="{solref}" solimp="{solimp}"/>
      <elasticity young="{p.young_pa}" poisson="{p.poisson}" thickness="{p.thickness_m}"
                  damping="{p.elastic_damping}" elastic2d="{p.elastic2d}"/>
      {edge}
    </flexcomp>
    <body name="tip" pos="0 0 0" gravcomp="1">
      <joint name="tip_x" type="slide" axis="1 0 0" range="-1.2 1.2" damping="1"/>
      <joint name="tip_y" type="slide" axis="0 1 0" range="-1.2 1.2" damping="1"/>
      <joint name="tip_z" type="slide" axis="0 0 1" range="-0.05 1.0" damping="1"/>
      <geom name="tip" type="sphere" size="{p.tip_radius_m}" mass="{p.tip_mass_kg}" rgba="0.1 0.1 0.1 1"
            friction="{p.tip_friction} 0.005 0.0001" priority="2" solref="{tip_solref}" contype="{tip_contype}" conaffinity="{tip_contype}" solimp="{solimp}"/>
      <site name="tcp" pos="0 0 -{p.tip_radius_m}" size="0.002"/>
    </body>
    <body name="grasp" mocap="true" pos="0 0 -1">
      <geom type="sphere" size="0.004" contype="0" conaffinity="0" rgba="1 0 0 0"/>
    </body>
  </worldbody>
  <equality>
    <connect name="grasp" body1="grasp" body2="garment_0" anchor="0 0 0" active="false"
             solref="{p.grasp_solref_s} 1"/>
  </equality>
  <actuator>
    <position name="tip_x" joint="tip_x" kp="{p.tip_kp}" kv="{p.tip_kv}"/>
    <position name="tip_y" joint="tip_y" kp="{p.tip_kp}" kv="{p.tip_kv}"/>
    <position name="tip_z" joint="tip_z" kp="{p.tip_kp}" kv="{p.tip_kv}"/>
    <!-- Force mode on z: a direct force, used while pressing and sliding. -->
    <motor name="tip_z_force" joint="tip_z" gear="1"/>
  </actuator>
  <keyframe>
    <key name="clear" qpos="{_fmt(np.concatenate([points.ravel() * 0, [tx, ty, tz]]))}"
         ctrl="{tx} {ty} {tz} 0"/>
  </keyframe>
</mujoco>
"""
