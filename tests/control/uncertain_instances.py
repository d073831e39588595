"""Helpers shared by the uncertainty tests: the true rows of translated instances."""

from __future__ import annotations

import numpy as np

from safe_envs.control import Kinematics, Spheres


def shifted_sphere_rows(kin: Kinematics, spheres: Spheres, offsets: np.ndarray):
    """True rows for every sampled offset: one plain Spheres primitive holding all the shifted
    centres (independent of the library's scenario code). Returns arrays shaped
    (n, count, ...)."""
    n, count, dim = offsets.shape
    shifted = Spheres(
        (spheres.centers[None] + offsets).reshape(-1, dim),
        np.tile(spheres.radii, n),
        keep=spheres.keep,
        velocities=np.tile(spheres.velocities, (n, 1)),
        accelerations=np.tile(spheres.accelerations, (n, 1)),
    )
    rows = shifted.linearize(kin)
    return (
        rows.derivatives.reshape(n, count, -1),
        rows.a.reshape(n, count, -1),
        rows.b.reshape(n, count),
    )
