"""dexfactory: a data factory for dexterous grasping (Shadow Hand, superquadric objects, MuJoCo)."""

import dexfactory.headless  # noqa: F401 - headless EGL rendering for library users too

__version__ = "0.1.0"
