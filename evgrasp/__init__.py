"""evgrasp: a MuJoCo digital twin of a neuromorphic grasping rig and its event-stream dataset pipeline."""
__version__ = "0.4.1"

from evgrasp.emulator import DVSEmulator, DVSParams

__all__ = ["DVSEmulator", "DVSParams", "__version__"]
