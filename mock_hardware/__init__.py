"""The simulated cell: garments, the MuJoCo scene, crumpling, pulls, mock drivers.

MuJoCo picks its OpenGL backend when it is first imported; default to
mesa's EGL so that rendering works headless (override with MUJOCO_GL).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
