"""The measures of a learned template (scripts/bench_template.py, metrics.json): reconstruction IoU, how square
the template is, how rigid each warp is (Kabsch residual, det J), the relative pose of two shapes recovered
from their warps, and the flows' Killing energy.

IoUs are counted on the cell centres of a regular grid of the box [-1, 1]^d.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from drskel.template.result import TemplateResult, grid_points
from drskel.template.shapes import Shape, rotation, square


def iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def reconstruction_iou(result: TemplateResult, index, shape: Shape, resolution: int = 256) -> float:
    """IoU of {I(·, z, 1) < 0} with the shape (``index``: a training shape's index or a code)."""
    points = grid_points(shape.dim, resolution)
    return iou(result.model.inside(result.decode(index, 1.0, points)), shape.inside(points))


def best_square(mask: np.ndarray, points: np.ndarray, pixel: float) -> tuple[float, tuple]:
    """The square closest to a 2D mask (IoU) and that IoU: from the mask's centroid and area, the angle by a
    1° search over the square's 90° symmetry, then Nelder-Mead on a soft IoU (coverage of a pixel-wide ramp)."""
    inside = points[mask]
    if len(inside) < 4:
        return 0.0, (0.0, 0.0, 0.0, 0.0)
    center = inside.mean(axis=0)
    side = float(np.sqrt(len(inside) * pixel * pixel))
    target = mask.astype(np.float64)

    def soft_iou(params):
        cx, cy, degrees, s = params
        if s <= 0:
            return 0.0
        cover = np.clip(0.5 - square(cx, cy, degrees, s).signed_distance(points) / pixel, 0.0, 1.0)
        return float(np.minimum(cover, target).sum() / np.maximum(cover, target).sum())

    angles = np.arange(-45.0, 45.0, 1.0)
    start_angle = angles[int(np.argmax([soft_iou((*center, a, side)) for a in angles]))]
    found = minimize(lambda p: -soft_iou(p), np.array([*center, start_angle, side]), method="Nelder-Mead",
                     options={"xatol": 1e-4, "fatol": 1e-6, "initial_simplex": None})
    cx, cy, degrees, s = found.x
    degrees = square_angle_error(degrees, signed=True)
    return iou(mask, square(cx, cy, degrees, s).inside(points)), (float(cx), float(cy), float(degrees), float(s))


def template_squareness(result: TemplateResult, resolution: int = 256) -> tuple[float, tuple]:
    """IoU of the template {f < 0} with its best-fitting square, and that square (cx, cy, degrees, side)."""
    points = grid_points(2, resolution)
    return best_square(result.model.inside(result.template_values(points)), points, 2.0 / resolution)


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The rotation R and translation t minimising |R source + t - target| (no reflection), and the RMS
    residual."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    H = (source - cs).T @ (target - ct)
    U, _, Vt = np.linalg.svd(H)
    flip = np.eye(source.shape[1])
    flip[-1, -1] = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ flip @ U.T
    t = ct - R @ cs
    residual = source @ R.T + t - target
    return R, t, float(np.sqrt(np.mean(np.sum(residual * residual, axis=1))))


def warp_rigidity(result: TemplateResult, index, shape: Shape, resolution: int = 96) -> dict:
    """How rigid shape ``index``'s warp is.

    * the template's interior grid points pushed through the inverse flow (t = 1 -> 0) into the shape's
      space, and their best rigid fit (Kabsch): R, t and the RMS residual;
    * det ∂D/∂x of the map (shape -> template, Liouville along the RK4) at the shape's interior grid points:
      the fraction in [0.98, 1.02] and the range.
    """
    points = grid_points(shape.dim, resolution)
    template_inside = points[result.model.inside(result.template_values(points))]
    carried, _ = result.warp(index, template_inside, 1.0, 0.0)
    R, t, rms = kabsch(template_inside, carried)
    _, log_det = result.warp(index, points[shape.inside(points)], 0.0, 1.0)
    det = np.exp(log_det)
    return {"rotation": R, "translation": t, "kabsch_rms": rms,
            "det_in_band": float(np.mean((det >= 0.98) & (det <= 1.02))),
            "det_min": float(det.min()), "det_max": float(det.max())}


def square_angle_error(degrees: float, signed: bool = False) -> float:
    """An angle between square poses modulo the square's 90° symmetry, in [-45°, 45°) (``signed``) or its size."""
    error = float((degrees + 45.0) % 90.0 - 45.0)
    return error if signed else abs(error)


def angle_of(R: np.ndarray) -> float:
    """The angle (degrees) of a 2D rotation matrix."""
    return float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))


def relative_pose(first: dict, second: dict, center_first: np.ndarray) -> tuple[float, np.ndarray]:
    """From two warps' rigid fits (template -> shape i: x = R_i y + t_i): the rotation angle of
    T_2 ∘ T_1⁻¹ and where it carries the first shape's centre."""
    R = second["rotation"] @ first["rotation"].T
    mapped = second["rotation"] @ (first["rotation"].T @ (np.asarray(center_first) - first["translation"])) \
        + second["translation"]
    return angle_of(R), mapped


def killing_energy(result: TemplateResult, index, dim: int, resolution: int = 64) -> float:
    """The Killing energy of a shape's flow, averaged over the trajectories of a grid of the box."""
    return result.killing_energy(index, grid_points(dim, resolution))


def pose_of(shape: Shape) -> tuple[np.ndarray, float]:
    """Centre and angle (degrees) of a built-in square."""
    cx, cy, degrees = shape.pose
    return np.array([cx, cy]), float(degrees)


def expected_rotation(first: Shape, second: Shape) -> np.ndarray:
    return rotation(pose_of(second)[1] - pose_of(first)[1])
