"""v2f: Vision-to-Force handover for contact-rich manipulation (ForceFlow), on MuJoCo or hardware."""

import os

# MuJoCo picks its OpenGL backend when first imported: render headless (EGL) unless the user chose.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
