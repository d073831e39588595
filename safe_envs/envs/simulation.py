"""A PyBullet physics client owned by one environment instance.

Each env holds its own :class:`Simulation` (one client, about 28 MB) and releases it in
``close()``. Constraint geometry is drawn with visual-only bodies (no collision shape), so it
appears in TinyRenderer images and never touches the physics.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Sequence

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils import bullet_client

# Colours of the constraint geometry in rendered images (RGBA).
WORKSPACE_RGBA = (0.1, 0.6, 0.1, 1.0)
HUMAN_RGBA = (0.95, 0.6, 0.45, 1.0)
OBSTACLE_RGBA = (0.85, 0.2, 0.2, 1.0)
GOAL_RGBA = (1.0, 0.85, 0.0, 1.0)
ROBOT_RGBA = (0.2, 0.35, 0.9, 1.0)


class Simulation:
    """One PyBullet client: DIRECT by default, GUI for ``render_mode="human"``.

    Args:
        timestep: physics step [s].
        gui: open the GUI (needs a display).
        gravity: gravity vector [m/s^2] in the world frame.
    """

    def __init__(
        self,
        timestep: float,
        gui: bool = False,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
    ) -> None:
        if gui and not _display_available():
            warnings.warn(
                "render_mode='human' needs a display for the PyBullet GUI and none was found "
                "(DISPLAY is unset); simulating headless instead",
                RuntimeWarning,
                stacklevel=3,
            )
            gui = False
        self.gui = gui
        self.client = _QuietClient(pybullet.GUI if gui else pybullet.DIRECT)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.client.setTimeStep(timestep)
        self.client.setGravity(*gravity)
        self.timestep = timestep
        self._closed = False

    def load_urdf(
        self,
        name: str,
        position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        fixed_base: bool = True,
    ) -> int:
        """Load a URDF from ``pybullet_data`` (or an absolute path); returns the body id."""
        return self.client.loadURDF(name, basePosition=position, useFixedBase=fixed_base)

    def add_sphere(
        self,
        radius: float,
        rgba: tuple[float, float, float, float] = OBSTACLE_RGBA,
        position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    ) -> int:
        """A visual-only sphere (drawn, never collides)."""
        shape = self.client.createVisualShape(pybullet.GEOM_SPHERE, radius=radius, rgbaColor=rgba)
        return self.client.createMultiBody(
            baseMass=0.0, baseVisualShapeIndex=shape, basePosition=position
        )

    def add_cylinder(
        self,
        radius: float,
        height: float,
        rgba: tuple[float, float, float, float],
        position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    ) -> int:
        """A visual-only upright cylinder (discs of the planar robots)."""
        shape = self.client.createVisualShape(
            pybullet.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=rgba
        )
        return self.client.createMultiBody(
            baseMass=0.0, baseVisualShapeIndex=shape, basePosition=position
        )

    def add_box_edges(
        self,
        lower: Sequence[float] | np.ndarray,
        upper: Sequence[float] | np.ndarray,
        rgba: tuple[float, float, float, float] = WORKSPACE_RGBA,
        thickness: float = 0.005,
    ) -> int:
        """The 12 edges of the axis-aligned box [lower, upper] as one visual-only body."""
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        centre, half = 0.5 * (lower + upper), 0.5 * (upper - lower)
        extents, offsets = [], []
        for axis in range(3):
            others = [k for k in range(3) if k != axis]
            for s1 in (-1.0, 1.0):
                for s2 in (-1.0, 1.0):
                    extent = np.full(3, 0.5 * thickness)
                    extent[axis] = half[axis]
                    offset = np.zeros(3)
                    offset[others[0]] = s1 * half[others[0]]
                    offset[others[1]] = s2 * half[others[1]]
                    extents.append(extent.tolist())
                    offsets.append(offset.tolist())
        shape = self.client.createVisualShapeArray(
            shapeTypes=[pybullet.GEOM_BOX] * 12,
            halfExtents=extents,
            visualFramePositions=offsets,
            rgbaColors=[list(rgba)] * 12,
        )
        return self.client.createMultiBody(
            baseMass=0.0, baseVisualShapeIndex=shape, basePosition=centre.tolist()
        )

    def add_slab(
        self,
        centre: Sequence[float] | np.ndarray,
        half_extents: Sequence[float] | np.ndarray,
        rgba: tuple[float, float, float, float],
    ) -> int:
        """A visual-only box (walls, track ends)."""
        shape = self.client.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=rgba
        )
        return self.client.createMultiBody(
            baseMass=0.0, baseVisualShapeIndex=shape, basePosition=list(centre)
        )

    def move(self, body: int, position: Sequence[float] | np.ndarray) -> None:
        """Place a marker body at ``position`` (orientation unchanged)."""
        self.client.resetBasePositionAndOrientation(body, list(position), (0.0, 0.0, 0.0, 1.0))

    def render(
        self,
        target: Sequence[float] | np.ndarray,
        distance: float,
        yaw: float,
        pitch: float,
        width: int = 320,
        height: int = 240,
    ) -> np.ndarray:
        """An RGB image ``(height, width, 3)`` uint8 from PyBullet's TinyRenderer."""
        view = self.client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(target),
            distance=distance,
            yaw=yaw,
            pitch=pitch,
            roll=0.0,
            upAxisIndex=2,
        )
        projection = self.client.computeProjectionMatrixFOV(
            fov=60.0, aspect=width / height, nearVal=0.05, farVal=100.0
        )
        _, _, rgba, _, _ = self.client.getCameraImage(
            width,
            height,
            viewMatrix=view,
            projectionMatrix=projection,
            renderer=pybullet.ER_TINY_RENDERER,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has disconnected the client."""
        return self._closed

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self.client.disconnect()
            except pybullet.error:
                pass


class _QuietClient(bullet_client.BulletClient):
    """A :class:`~pybullet_utils.bullet_client.BulletClient` connected without an
    ``options`` string.

    ``BulletClient`` always passes ``options=""`` to ``pybullet.connect``, and PyBullet's C
    code echoes any options string it is given as ``argv[0]=...`` on the process's stdout
    (fd 1, so redirecting ``sys.stdout`` does not catch it): one line per env made, in test
    output, CLI tables and notebooks. Connecting without the argument prints nothing, needs
    no file-descriptor redirect and is therefore safe with threads. Everything else
    (methods bound to the client id, disconnect on garbage collection) is BulletClient's.
    """

    def __init__(self, connection_mode: int) -> None:
        self._shapes: dict = {}
        self._pid = os.getpid()
        self._client = pybullet.connect(connection_mode)
        if self._client < 0:
            raise RuntimeError(f"PyBullet could not connect (mode {connection_mode})")


#: PyBullet's MAX_PHYSICS_CLIENTS: client ids are the slots 0 .. 1023, the lowest free one first
MAX_CLIENTS = 1024


def connected_clients() -> list[int]:
    """Ids of the PyBullet clients connected in this process (any owner, not only envs).

    PyBullet hands out the lowest free of its ``MAX_CLIENTS`` slots, so scanning them all
    (about 0.3 ms) counts every client, including those whose Python object is gone but
    that were never disconnected.
    """
    return [i for i in range(MAX_CLIENTS) if pybullet.isConnected(physicsClientId=i)]


def _display_available() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True
