"""The MuJoCo digital twin of the grasping rig (scene, arm, LEDs, objects, motion, ground truth).

Off-screen rendering needs an OpenGL backend; EGL is the default when MUJOCO_GL is unset
(it must be set before mujoco is first imported, hence here).
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
