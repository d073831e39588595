"""Optional dependencies, imported when a feature needs them, with the install line to fix."""

from __future__ import annotations

import importlib
from types import ModuleType

from ..control.errors import SafeEnvsError

#: module -> (pip package, extra of safe-envs that brings it)
EXTRAS = {
    "ray": ("ray", "sweep"),
    "matplotlib": ("matplotlib", "training"),
    "imageio": ("imageio imageio-ffmpeg", "training"),
    "imageio_ffmpeg": ("imageio-ffmpeg", "training"),
    "supersuit": ("supersuit", "training"),
    "stable_baselines3": ("stable-baselines3", "training"),
    "tensorboard": ("tensorboard", "training"),
    "rl_zoo3": ("rl_zoo3", "zoo"),
}


class MissingExtra(SafeEnvsError, RuntimeError):
    """A feature needs a package that is not installed; the message says how to get it."""


def require(module: str, feature: str) -> ModuleType:
    """``import module``, or MissingExtra naming ``feature`` and the pip command."""
    try:
        return importlib.import_module(module)
    except ImportError:
        package, extra = EXTRAS.get(module, (module, "training"))
        raise MissingExtra(
            f"{feature} needs {package}: pip install 'safe-envs[{extra}]' (or pip install "
            f"{package})"
        ) from None
