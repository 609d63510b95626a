"""Scene stage: the rig, its motion, the object library and grasp candidates."""
import sim  # noqa: F401  (MUJOCO_GL default before mujoco is imported)

from sim.envs.objects import OBJECT_NAMES  # noqa: E402
from sim.envs.rig import GraspRig, Layers, RigConfig, Step, compose, rgb_to_intensity, STEP_NAMES  # noqa: E402

__all__ = ["GraspRig", "RigConfig", "Step", "Layers", "compose", "rgb_to_intensity", "OBJECT_NAMES", "STEP_NAMES"]
