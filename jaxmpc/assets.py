"""Where the robot data lives: the installed example-robot-data package.

The Solo12 URDF and its meshes are the single source of robot data; nothing
from them is copied into this repository.
"""

import functools
import importlib.metadata
import os

__all__ = ["example_robot_data_dir", "solo12_urdf_path", "resolve_package_uri"]


@functools.lru_cache(maxsize=None)
def example_robot_data_dir() -> str:
    """The ``share/example-robot-data`` folder of the installed distribution.

    The environment variable ``EXAMPLE_ROBOT_DATA_DIR``, when set, names such a
    folder instead (a copy of the data on a machine without the package).
    """
    override = os.environ.get("EXAMPLE_ROBOT_DATA_DIR")
    if override:
        if not os.path.isdir(override):
            raise RuntimeError(f"EXAMPLE_ROBOT_DATA_DIR={override} is not a folder")
        return override
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as e:
        raise RuntimeError("example-robot-data is not installed: pip install example-robot-data") from e
    path = str(dist.locate_file(os.path.join("cmeel.prefix", "share", "example-robot-data")))
    if not os.path.isdir(path):
        raise RuntimeError(f"example-robot-data has no data folder at {path}")
    return path


def solo12_urdf_path() -> str:
    """Path of ``robots/solo_description/robots/solo12.urdf``."""
    return os.path.join(example_robot_data_dir(), "robots", "solo_description", "robots", "solo12.urdf")


def resolve_package_uri(uri: str) -> str:
    """Turn a ``package://example-robot-data/...`` mesh URI into a file path."""
    prefix = "package://example-robot-data/"
    if not uri.startswith(prefix):
        raise ValueError(f"unsupported mesh URI {uri!r}: only {prefix}... is known")
    return os.path.join(example_robot_data_dir(), uri[len(prefix):])
