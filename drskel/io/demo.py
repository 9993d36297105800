"""Analytic oriented point clouds: the built-in demo input and test shapes with known skeletons."""

from __future__ import annotations

import numpy as np

from drskel.errors import InputError
from drskel.io.clouds import PointCloud


def torus_cloud(major: float = 0.7, minor: float = 0.2, count: int = 10_000, seed: int = 0) -> PointCloud:
    """Area-uniform points with outward normals on a torus around the z axis.

    The core circle (the medial axis) has radius ``major`` in z = 0; the tube radius is ``minor``.
    Uniform in area: the tube angle is drawn with density proportional to the local ring
    radius ``major + minor cos(v)`` (rejection sampling).
    """
    if not 0 < minor < major:
        raise InputError(f"torus_cloud: expected 0 < minor < major, got minor={minor}, major={major}")
    rng = np.random.default_rng(seed)
    tube = np.empty(0)
    while tube.size < count:
        v = rng.uniform(0.0, 2.0 * np.pi, 2 * count)
        keep = rng.uniform(0.0, major + minor, v.size) < major + minor * np.cos(v)
        tube = np.concatenate([tube, v[keep]])
    v = tube[:count]
    u = rng.uniform(0.0, 2.0 * np.pi, count)
    normals = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    ring = np.stack([major * np.cos(u), major * np.sin(u), np.zeros(count)], axis=1)
    return PointCloud(ring + minor * normals, normals, source=f"analytic torus (R={major}, r={minor})")
