"""The MuJoCo digital twin of the grasping rig (scene, arm, LEDs, objects, motion, ground truth).

Off-screen rendering needs an OpenGL backend; EGL is the default when MUJOCO_GL is unset
(it must be set before mujoco is first imported, hence here).  mujoco loads the backend
on import, so a missing or broken backend fails here, with one line naming the fix.

Mesa's software rasteriser (llvmpipe) runs in the calling thread unless LP_NUM_THREADS is set:
at 240x180 its worker threads cost more than they save (1.15 vs 1.55 ms per wrist frame on this
2-core machine), and generation already runs one process per core.
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

try:
    import mujoco  # noqa: F401
except Exception as e:  # noqa: BLE001 - every backend failure has the same fix
    raise RuntimeError(
        f"cannot load MuJoCo with the OpenGL backend MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
        f"({type(e).__name__}: {e}); set MUJOCO_GL=egl or osmesa and install libegl1 / libosmesa6"
    ) from None
