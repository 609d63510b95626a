"""evgrasp: a MuJoCo digital twin of a neuromorphic grasping rig and its event-stream dataset pipeline."""
__version__ = "0.1.0"
