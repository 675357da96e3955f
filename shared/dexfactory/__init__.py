"""dexfactory: a data factory for dexterous grasping (Shadow Hand, superquadric objects, MuJoCo)."""

import os

# MuJoCo picks its OpenGL backend when it is first imported; headless EGL unless the user chose otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
