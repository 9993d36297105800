"""What a morph writes: frames (2D contours as SVG and a PNG strip; 3D marching-cubes meshes), the volume curve,
the particle check, the skeleton of each frame, and (3D) the film strip sphere-traced by drskel's Mitsuba
integrator with an animated GIF. Every function writes into a folder it is given (the caller's temp folder)."""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np

from drskel.morph.shapes import surface_points
from drskel.viz import frames as viz_frames
from drskel.viz.frames import box_coordinates, frame_name, write_mesh_ply

log = logging.getLogger(__name__)


def frame_times(frames: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, frames)


def grid_values(morph, t: float, resolution: int) -> np.ndarray:
    """f(., t) on the cell centres of a resolution^d grid of [-1, 1]^d, shaped (resolution,) * d ('ij')."""
    from drskel.morph.shapes import grid_points

    points = grid_points(morph.dim, resolution)
    return morph.values(points, t)[0].reshape((resolution,) * morph.dim)


def contours_2d(values: np.ndarray) -> list[np.ndarray]:
    """The zero contours of a 2D grid of f, in box coordinates (x, y)."""
    from skimage.measure import find_contours

    resolution = values.shape[0]
    return [box_coordinates(c, resolution) for c in find_contours(values, 0.0)]


def write_svg(path: Path, contours: list[np.ndarray], size: int = 400) -> None:
    def xy(p):
        return f"{(p[0] + 1) * size / 2:.2f},{(1 - p[1]) * size / 2:.2f}"

    paths = "".join(f'<polyline fill="none" stroke="black" stroke-width="1.5" points="{" ".join(xy(p) for p in c)}"/>'
                    for c in contours)
    path.write_text(f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" height="{size}" '
                    f'viewBox="0 0 {size} {size}"><rect width="100%" height="100%" fill="white"/>{paths}</svg>\n')


def write_frames(out: Path, morph, times, resolution: int, skeletons: list | None = None) -> dict:
    """frames/t_X.svg (2D) or frames/t_X.ply (3D) at each time, and frames.png (2D strip)."""
    folder = out / "frames"
    folder.mkdir(parents=True, exist_ok=True)
    info = {}
    all_contours = []
    for t in times:
        values = grid_values(morph, t, resolution)
        if morph.dim == 2:
            contours = contours_2d(values)
            write_svg(folder / f"{frame_name(t)}.svg", contours)
            all_contours.append(contours)
            info[frame_name(t)] = {"contours": len(contours)}
        else:
            info[frame_name(t)] = {"faces": write_mesh_ply(folder / f"{frame_name(t)}.ply", values)}
    if morph.dim == 2:
        _strip_2d(out / "frames.png", times, all_contours, skeletons)
    return info


def _strip_2d(path: Path, times, contours, skeletons) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(times), figsize=(1.6 * len(times), 1.9), squeeze=False)
    for k, (ax, t) in enumerate(zip(axes[0], times)):
        for c in contours[k]:
            ax.fill(c[:, 0], c[:, 1], color="#9ecae1", lw=0)
            ax.plot(c[:, 0], c[:, 1], color="#08519c", lw=0.8)
        title = f"t = {t:.2f}"
        if skeletons and skeletons[k] is not None:
            mesh = skeletons[k]["mesh"]
            for a, b in mesh.edges:
                ax.plot(mesh.vertices[[a, b], 0], mesh.vertices[[a, b], 1], color="#cb181d", lw=0.7)
            title += f"\nb = {tuple(skeletons[k]['betti'])}"
        ax.set_title(title, fontsize=7)
        ax.plot([-1, 1, 1, -1, -1], [-1, -1, 1, 1, -1], color="#cccccc", lw=0.6)  # the box: the motion shows
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_volume(out: Path, times, volumes, reference: np.ndarray, label: str) -> None:
    """volume.csv (t, volume, V/V(0), V/reference) and volume.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(out / "volume.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t", "volume", "ratio_to_t0", "ratio_to_reference"])
        for t, v, r in zip(times, volumes, reference):
            writer.writerow([f"{t:.4f}", f"{v:.8g}", f"{v / volumes[0]:.6f}", f"{v / r:.6f}"])
    fig, ax = plt.subplots(figsize=(4.5, 3))
    ax.plot(times, volumes / volumes[0], "o-", ms=3, label="V(t) / V(0)")
    ax.plot(times, reference / reference[0], "k--", lw=0.8, label=label)
    ax.set_xlabel("t")
    ax.set_ylabel("volume ratio")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "volume.png", dpi=120)
    plt.close(fig)


def write_losses(path: Path, columns, history: np.ndarray) -> None:
    """losses.csv: one row per morph step (step, lr, each unweighted term, the weighted total)."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in history:
            writer.writerow([int(row[0])] + [f"{value:.9g}" for value in row[1:]])


def advect(morph, points: np.ndarray, steps: int = 20) -> np.ndarray:
    """RK4 of dx/dt = V(x, t) from t = 0 to 1: (steps + 1, N, d) positions."""
    h = 1.0 / steps
    path = [points]
    x = points
    for k in range(steps):
        t = k * h
        k1 = morph.velocity(x, t)
        k2 = morph.velocity(x + 0.5 * h * k1, t + 0.5 * h)
        k3 = morph.velocity(x + 0.5 * h * k2, t + 0.5 * h)
        k4 = morph.velocity(x + h * k3, t + h)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        path.append(x)
    return np.stack(path)


def particle_check(out: Path | None, morph, g0, g1, count: int = 1000, seed: int = 0) -> dict:
    """Points of S0 advected by V to t = 1 and their distance |g1| to S1 (box side 2); trajectories.png."""
    start = surface_points(g0, count, seed=seed)
    path = advect(morph, start)
    distance = np.abs(g1.values(path[-1])[0])
    result = {"particles": count, "mean_distance": float(distance.mean()), "max_distance": float(distance.max()),
              "mean_distance_of_box_side": float(distance.mean() / 2.0)}
    if out is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4, 4))
        shown = path[:, :: max(1, count // 150)]
        ax.plot(shown[..., 0], shown[..., 1], color="#bbbbbb", lw=0.5)
        ax.plot(start[:, 0], start[:, 1], ".", ms=1.5, color="#2171b5", label="S0 (t = 0)")
        ax.plot(path[-1, :, 0], path[-1, :, 1], ".", ms=1.5, color="#cb181d", label="advected to t = 1")
        ends = surface_points(g1, count, seed=seed + 1)
        ax.plot(ends[:, 0], ends[:, 1], ".", ms=0.8, color="#238b45", label="S1")
        ax.set_title(f"particles: mean |g1| = {distance.mean():.4f}" + (" (x, y)" if morph.dim == 3 else ""),
                     fontsize=8)
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.legend(fontsize=6, loc="lower right")
        fig.tight_layout()
        fig.savefig(out / "trajectories.png", dpi=120)
        plt.close(fig)
    return result


def frame_skeletons(out: Path, morph, times, samples: int) -> list:
    """The skeleton of each frame by drskel's extraction; per frame its Betti numbers (None where it failed).

    A frame that is an exact distance (t = 0, 1 with exact ends: :func:`drskel.morph.shapes.is_exact_distance`)
    is traced by depth, the others by the paper's criterion (least |grad u|), blind on an exact distance."""
    from drskel.config import skeleton_preset
    from drskel.errors import InputError
    from drskel.morph.shapes import is_exact_distance
    from drskel.skeleton.extract import extract_skeleton, write_skeleton

    results = []
    for t in times:
        field = morph.at(t)
        criterion = "depth" if is_exact_distance(field) else "grad_norm"
        config = skeleton_preset("glyph" if morph.dim == 2 else "fast", samples=samples, support_distance=0.0,
                                 criterion=criterion)
        try:
            skeleton = extract_skeleton(field, config)
        except (InputError, ValueError) as error:
            log.warning("skeleton at t = %.2f: %s", t, error)
            results.append(None)
            continue
        write_skeleton(out / "skeletons" / frame_name(t), skeleton)
        results.append({"t": float(t), "betti": list(skeleton.betti), "balls": len(skeleton.mesh.vertices),
                        "criterion": criterion, "mesh": skeleton.mesh})
    return results


def topology_changes(skeletons: list) -> list[dict]:
    """Where the skeleton's Betti numbers change between consecutive frames."""
    changes = []
    known = [s for s in skeletons if s is not None]
    for a, b in zip(known, known[1:]):
        if a["betti"] != b["betti"]:
            changes.append({"between": [a["t"], b["t"]], "from": a["betti"], "to": b["betti"]})
    return changes


def film_strip(out: Path, morph, times, size: int = 192, skeletons: list | None = None) -> None:
    """3D: each frame sphere-traced by drskel's Mitsuba integrator (the slice f(., t) as a field), labelled with
    t and its skeleton's Betti numbers: film.png and morph.gif."""
    frames = []
    for k, t in enumerate(times):
        label = f"t = {t:.2f}"
        skeleton = skeletons[k] if skeletons else None
        if skeleton is not None:
            label += f"  b = {tuple(skeleton['betti'])}"
        frames.append((morph.at(t), label))
    viz_frames.film_strip(out / "film.png", frames, size, gif=out / "morph.gif")


def gif_2d(out: Path, morph, times, resolution: int = 192) -> None:
    """2D: the filled frames as morph.gif."""
    from PIL import Image

    frames = []
    for t in times:
        inside = grid_values(morph, t, resolution) < 0
        image = np.where(inside.T[::-1], 40, 250).astype(np.uint8)  # 'ij' grid -> image rows top-down
        frames.append(Image.fromarray(image))
    frames[0].save(out / "morph.gif", save_all=True, append_images=frames[1:] + frames[-2:0:-1], duration=120, loop=0)
