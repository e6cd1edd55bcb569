"""The simulated cell: a compiled MuJoCo model, its state, and its sensors."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from drivers.errors import RobotAppError
from mock_hardware.garments import GarmentOutline
from mock_hardware.intersections import LAYER_MIN_HOPS, hop_distances, layer_crossings
from mock_hardware.mesh import DEFAULT_TARGET_VERTICES, GarmentMesh, mesh_outline, min_element_separation
from mock_hardware.physics import DEFAULT_PHYSICS, CellPhysics
from mock_hardware.scene import TIP_CLEAR_XYZ, Appearance, SimCameraConfig, build_cell_xml


_SNAPSHOT_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


class SimulationError(RobotAppError):
    """The physics diverged (NaN or runaway velocities)."""


@dataclass(frozen=True)
class CellSnapshot:
    """Everything needed to put the cell back exactly where it was."""

    # MuJoCo's integration state (mjSTATE_INTEGRATION): positions, velocities, controls, mocap, equality flags,
    # time and the solver's warm start, without which a restored cloth leaves the live one's path within a pull.
    state: np.ndarray
    extra: dict = field(default_factory=dict)


class SimCell:
    """Table, one garment and a rubber tip on three position-servoed slides."""

    MAX_SPEED_M_S = 20.0  # anything faster is a blow-up, not cloth

    def __init__(
        self,
        outline: GarmentOutline,
        physics: CellPhysics = DEFAULT_PHYSICS,
        camera: SimCameraConfig = SimCameraConfig(),
        appearance: Appearance = Appearance(),
        target_vertices: int = DEFAULT_TARGET_VERTICES,
        mesh: GarmentMesh | None = None,
    ) -> None:
        self.outline = outline
        self.camera = camera
        self.appearance = appearance
        self.mesh = mesh if mesh is not None else mesh_outline(outline, target_vertices)
        # A fine mesh or a narrow notch puts flat elements close: thin the sheet to fit (physics.py).
        radius = physics.flex_radius_for(min_element_separation(self.mesh))
        self.physics = physics if radius == physics.flex_radius_m else replace(physics, flex_radius_m=radius)
        self.model = mujoco.MjModel.from_xml_string(build_cell_xml(self.mesh, self.physics, camera, appearance))
        self.data = mujoco.MjData(self.model)
        self._flex_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_FLEX, "garment")
        self._tip_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "tip")
        self._tip_qpos = np.array(
            [self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ("tip_x", "tip_y", "tip_z")]
        )
        self._tip_dof = np.array(
            [self.model.jnt_dofadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in ("tip_x", "tip_y", "tip_z")]
        )
        self._z_position_actuator = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, "tip_z")
        self._z_force_actuator = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_ACTUATOR, "tip_z_force")
        self._grasp_eq = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp")
        start = self.model.flex_vertadr[self._flex_id]
        count = self.model.flex_vertnum[self._flex_id]
        self._vert_bodies = self.model.flex_vertbodyid[start : start + count].copy()
        self._apply_air_drag()
        self._triangles = self.mesh.triangles
        self.flat_area_m2 = self.mesh.area_m2
        self._hops: np.ndarray | None = None  # mesh-edge distances, made on first use
        self._layer_crossings: int | None = None  # of the state now; None until counted
        # Motions run again at a finer timestep (mock_hardware/refine.py), for benchmarks.
        self.fine_reruns = 0
        self.reset()

    # --- state ---------------------------------------------------------------
    def reset(self) -> None:
        """Garment flat at the origin, tip clear of the view."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        self.position_mode()
        self.data.ctrl[:3] = self.tip_xyz
        mujoco.mj_forward(self.model, self.data)
        self._layer_crossings = None

    def snapshot(self) -> CellSnapshot:
        state = np.empty(mujoco.mj_stateSize(self.model, _SNAPSHOT_STATE))
        mujoco.mj_getState(self.model, self.data, state, _SNAPSHOT_STATE)
        return CellSnapshot(state, {"layer_crossings": self._layer_crossings})

    def restore(self, snap: CellSnapshot) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.position_mode()  # the z actuator's gains live in the model, not in the state
        mujoco.mj_setState(self.model, self.data, snap.state, _SNAPSHOT_STATE)
        mujoco.mj_forward(self.model, self.data)
        self._layer_crossings = snap.extra.get("layer_crossings")

    def _apply_air_drag(self) -> None:
        """Linear air drag on every cloth vertex, as damping of its three slide joints."""
        m = self.model
        vertex_mass = m.body_mass[self._vert_bodies]
        drag_n_s_m = self.physics.air_drag_kg_s_m2 * vertex_mass / self.physics.areal_density_kg_m2
        for body, drag in zip(self._vert_bodies, drag_n_s_m):
            dofs = slice(m.body_dofadr[body], m.body_dofadr[body] + m.body_dofnum[body])
            m.dof_damping[dofs] = drag

    # --- stepping ------------------------------------------------------------
    @property
    def dt(self) -> float:
        return float(self.model.opt.timestep)

    def step(self, n: int = 1) -> None:
        self._layer_crossings = None
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)
        self._check_finite()

    def forward(self) -> None:
        """Positions, contacts and sensors computed from the state now (mj_step leaves those of its start)."""
        mujoco.mj_forward(self.model, self.data)

    @contextmanager
    def timestep(self, dt_s: float) -> Iterator[None]:
        """Step at ``dt_s`` inside the block (why: mock_hardware/refine.py)."""
        before = self.model.opt.timestep
        self.model.opt.timestep = dt_s
        try:
            yield
        finally:
            self.model.opt.timestep = before

    def _check_finite(self) -> None:
        d = self.data
        diverged = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
        if diverged or not np.all(np.isfinite(d.qvel)) or np.abs(d.qvel).max() > self.MAX_SPEED_M_S:
            raise SimulationError(
                f"the simulation diverged at t={d.time:.3f}s; try a smaller timestep or a coarser mesh "
                "(CellPhysics.timestep_s, --vertices)"
            )

    def settle(self, max_time_s: float = 2.0, speed_tol_m_s: float = 0.01, min_time_s: float = 0.1) -> float:
        """Step until the garment is at rest; return the simulated time spent."""
        steps_per_check = max(1, int(0.02 / self.dt))
        t0 = self.data.time
        while self.data.time - t0 < max_time_s:
            self.step(steps_per_check)
            if self.data.time - t0 >= min_time_s and self.max_vertex_speed() < speed_tol_m_s:
                break
        return float(self.data.time - t0)

    # --- garment ---------------------------------------------------------------
    @property
    def vertices(self) -> np.ndarray:
        """World positions of the garment's vertices, (V, 3)."""
        start = self.model.flex_vertadr[self._flex_id]
        return self.data.flexvert_xpos[start : start + len(self._vert_bodies)]

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3) vertex indices of the garment's triangles."""
        return self._triangles

    def layer_crossings(self) -> int:
        """Mesh edges piercing a triangle of another part of the garment now (mock_hardware/intersections.py)."""
        if self._layer_crossings is None:
            if self._hops is None:
                self._hops = hop_distances(self._triangles, len(self._vert_bodies), max_hops=LAYER_MIN_HOPS - 1)
            self._layer_crossings = layer_crossings(self.vertices, self._triangles, self._hops)
        return self._layer_crossings

    def sunk_into_table(self) -> bool:
        """Is some vertex deeper in the table than the sheet is thick (one flex radius below it)?"""
        return bool(self.vertices[:, 2].min() < -self.physics.flex_radius_m)

    def max_vertex_speed(self) -> float:
        dofs = self.model.body_dofadr[self._vert_bodies]
        v = self.data.qvel[dofs[:, None] + np.arange(3)]
        return float(np.sqrt((v**2).sum(axis=1)).max())

    def place_garment(self, xy_m: np.ndarray, yaw_rad: float) -> None:
        """Move the (flat or crumpled) garment rigidly in the table plane."""
        verts = self.vertices.copy()
        centre = verts[:, :2].mean(axis=0)
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        R = np.array([[c, -s], [s, c]])
        new_xy = (verts[:, :2] - centre) @ R.T + np.asarray(xy_m)
        self._set_vertex_positions(np.column_stack([new_xy, verts[:, 2]]))

    def _set_vertex_positions(self, positions: np.ndarray) -> None:
        # Each vertex body sits at its reference position plus its three slide
        # joints' values, so qpos is the offset from the reference.
        ref = self.model.body_pos[self._vert_bodies]
        qadr = self.model.body_jntadr[self._vert_bodies]
        qpos_adr = self.model.jnt_qposadr[qadr]
        self.data.qpos[qpos_adr[:, None] + np.arange(3)] = positions - ref
        dofs = self.model.body_dofadr[self._vert_bodies]
        self.data.qvel[dofs[:, None] + np.arange(3)] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._layer_crossings = None

    def coverage(self) -> float:
        """Projected area of the garment on the table over its flat area."""
        from mock_hardware.coverage import projected_area_m2

        return projected_area_m2(self.vertices[:, :2], self._triangles) / self.flat_area_m2

    # --- grasping (crumpling) ----------------------------------------------------
    def grasp(self, vertex: int) -> None:
        """Attach vertex to the invisible grasp point (a soft connect)."""
        m, d = self.model, self.data
        m.eq_obj2id[self._grasp_eq] = self._vert_bodies[vertex]
        m.eq_data[self._grasp_eq, :6] = 0.0  # both anchors at the body origins
        d.mocap_pos[0] = self.vertices[vertex]
        d.eq_active[self._grasp_eq] = 1

    def move_grasp(self, target_xyz: np.ndarray, speed_m_s: float) -> None:
        start = self.data.mocap_pos[0].copy()
        target = np.asarray(target_xyz, dtype=float)
        n = max(1, int(np.linalg.norm(target - start) / speed_m_s / self.dt))
        for k in range(1, n + 1):
            self.data.mocap_pos[0] = start + (target - start) * k / n
            self.step()

    def release(self) -> None:
        self.data.eq_active[self._grasp_eq] = 0
        self.data.mocap_pos[0] = (0.0, 0.0, -1.0)

    # --- tip -----------------------------------------------------------------
    @property
    def tip_xyz(self) -> np.ndarray:
        """Centre of the tip sphere in the world."""
        return self.data.qpos[self._tip_qpos].copy()

    @property
    def tcp_xyz(self) -> np.ndarray:
        """The tool centre point: the bottom of the rubber tip."""
        return self.tip_xyz - np.array([0.0, 0.0, self.physics.tip_radius_m])

    def set_tip_target(self, xyz: np.ndarray) -> None:
        self.data.ctrl[:3] = xyz

    def force_mode(self, press_force_n: float, damping_n_s_m: float = 60.0) -> None:
        """Drive z by force (the tip pushes down with press_force_n), like UR force mode.

        x and y stay position-servoed; z keeps only a damper, so the tip rides
        over folds with a constant press instead of ploughing into them.
        """
        m, z = self.model, self._z_position_actuator
        m.actuator_gainprm[z, 0] = 0.0
        m.actuator_biasprm[z, 1] = 0.0
        m.actuator_biasprm[z, 2] = -damping_n_s_m
        self.data.ctrl[self._z_force_actuator] = -press_force_n

    def position_mode(self) -> None:
        """Back to position control on z, holding the current height."""
        m, z = self.model, self._z_position_actuator
        kp, kv = self.physics.tip_kp, self.physics.tip_kv
        m.actuator_gainprm[z, 0] = kp
        m.actuator_biasprm[z, 1] = -kp
        m.actuator_biasprm[z, 2] = -kv
        self.data.ctrl[self._z_force_actuator] = 0.0
        self.data.ctrl[z] = self.tip_xyz[2]

    @property
    def in_force_mode(self) -> bool:
        return bool(self.model.actuator_gainprm[self._z_position_actuator, 0] == 0.0)

    def teleport_tip(self, xyz: np.ndarray) -> None:
        """Put the tip somewhere at rest (only where it touches nothing)."""
        self.data.qpos[self._tip_qpos] = xyz
        self.data.qvel[self._tip_dof] = 0.0
        self.position_mode()
        self.data.ctrl[:3] = xyz
        mujoco.mj_forward(self.model, self.data)

    def surface_height_m(self, xy: np.ndarray, radius_m: float = 0.03) -> float:
        """Highest garment point within radius_m of xy (0 for bare table)."""
        verts = self.vertices
        near = np.linalg.norm(verts[:, :2] - np.asarray(xy), axis=1) < radius_m
        return float(verts[near, 2].max() + self.physics.flex_radius_m) if near.any() else 0.0

    def park_tip(self) -> None:
        self.teleport_tip(np.array(TIP_CLEAR_XYZ))

    def tip_contact_force(self) -> np.ndarray:
        """Net contact force on the tip in the world frame (what a wrist F/T sees).

        Positive z pushes the tip up, i.e. it is the press force.
        """
        m, d = self.model, self.data
        total = np.zeros(3)
        f6 = np.zeros(6)
        # Find the tip's few contacts with array ops: a crumpled garment has hundreds of
        # self-contacts, and a Python loop over them cost 3-5 % of a pull (more under load).
        geoms = d.contact.geom[: d.ncon]
        for i in np.nonzero((geoms == self._tip_geom).any(axis=1))[0]:
            con = d.contact[int(i)]
            mujoco.mj_contactForce(m, d, int(i), f6)
            # contact frame rows: normal, tangent1, tangent2; force acts on geom[1]
            world = con.frame.reshape(3, 3).T @ f6[:3]
            total += world if con.geom[1] == self._tip_geom else -world
        return total

    def tip_touches_garment(self) -> bool:
        d = self.data
        n = d.ncon
        tip = (d.contact.geom[:n] == self._tip_geom).any(axis=1)
        garment = (d.contact.flex[:n] == self._flex_id).any(axis=1)
        return bool((tip & garment).any())
