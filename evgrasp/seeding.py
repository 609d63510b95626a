"""Seeds from identities: the same run seed and the same names give the same random streams,
whatever the order, the worker or the process (strings enter by crc32, not ``hash()``, which
changes between processes)."""
from __future__ import annotations

import zlib
from importlib import metadata

import numpy as np

__all__ = ["identity_seed", "library_versions"]

# The libraries whose output enters an episode's bytes: the same seed gives the same bytes only under the
# same versions of these (manifold3d's booleans mesh the tool objects; MuJoCo renders and steps the scene).
BYTE_LIBRARIES = ("mujoco", "numpy", "numba", "manifold3d", "trimesh", "opencv-python-headless", "scipy")


def identity_seed(*keys) -> np.random.SeedSequence:
    """SeedSequence of ``keys``: ints as they are, strings by their crc32 (e.g. run seed, object name, index)."""
    entropy = []
    for k in keys:
        if isinstance(k, str):
            entropy.append(zlib.crc32(k.encode()))
        elif isinstance(k, (int, np.integer)) and not isinstance(k, bool):
            entropy.append(int(k))
        else:
            raise ValueError(f"seed keys must be ints or strings, got {k!r} ({type(k).__name__})")
    return np.random.SeedSequence(entropy)


def library_versions() -> dict[str, str]:
    """Installed versions of BYTE_LIBRARIES ("absent" where one is not installed)."""
    out = {}
    for name in BYTE_LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out
