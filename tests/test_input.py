"""Tests of drskel.io.clouds: every reader, normalisation, mesh sampling and every bad-input message."""

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from drskel.io.clouds import (
    MIN_POINTS,
    InputError,
    Normalization,
    PointCloud,
    load_point_cloud,
    normalize,
    sample_mesh,
    save_point_cloud,
)

DATA = Path(__file__).resolve().parent / "data"  # shipped with the tests (data/README.md)

# The unit cube [0, 1]^3 as 6 outward (counter-clockwise from outside) quads.
CUBE_VERTICES = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=float
)
CUBE_QUADS = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]]


def sphere_cloud(count=200, dim=3, seed=1, radius=2.0, center=(1.0, -2.0, 3.0)):
    """Points on a sphere (circle in 2D) with outward normals: a known, exact oriented cloud."""
    normals = np.random.default_rng(seed).normal(size=(count, dim))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.asarray(center[:dim]) + radius * normals, normals


def write_rows(path, rows, separator="\t", header=""):
    text = header + "".join(separator.join(repr(float(v)) for v in row) + "\n" for row in rows)
    path.write_text(text)
    return path


def write_obj(path, vertices, polygons, style="plain"):
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
    if style == "plain":
        lines += ["f " + " ".join(str(i + 1) for i in polygon) for polygon in polygons]
    else:  # "v/vt/vn" references with negative (relative) vertex indices
        lines += ["vt 0 0", "vn 0 0 1"]
        lines += ["f " + " ".join(f"{i - len(vertices)}/1/1" for i in polygon) for polygon in polygons]
    path.write_text("# test mesh\no cube\n" + "\n".join(lines) + "\n")
    return path


def write_ply(path, columns, values, encoding, faces=None):
    """PLY with a vertex element of (name, numpy type) columns; optional triangle faces."""
    ply_names = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int"}
    header = ["ply", f"format {encoding} 1.0", "comment written by test_input", f"element vertex {len(values)}"]
    header += [f"property {ply_names[kind]} {name}" for name, kind in columns]
    if faces is not None:
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    header += ["end_header"]
    head = ("\n".join(header) + "\n").encode()
    if encoding == "ascii":
        body = "".join(" ".join(repr(v.item()) for v in row) + "\n" for row in values)
        if faces is not None:
            body += "".join("3 " + " ".join(str(i) for i in face) + "\n" for face in faces)
        path.write_bytes(head + body.encode())
    else:
        endian = "<" if encoding == "binary_little_endian" else ">"
        table = np.zeros(len(values), dtype=[(name, endian + kind) for name, kind in columns])
        for k, (name, _) in enumerate(columns):
            table[name] = values[:, k]
        path.write_bytes(head + table.tobytes())
    return path


def on_cube_surface(points, normals, tol=1e-12):
    """For each sample: inside [0,1]^3, on some face, and its normal is that face's outward normal."""
    assert np.all(points > -tol) and np.all(points < 1 + tol)
    distance_to_faces = np.minimum(np.abs(points), np.abs(points - 1))
    axis = np.argmin(distance_to_faces, axis=1)
    assert np.all(distance_to_faces[np.arange(len(points)), axis] < tol)
    side = np.where(points[np.arange(len(points)), axis] > 0.5, 1.0, -1.0)
    expected = np.zeros_like(normals)
    expected[np.arange(len(points)), axis] = side
    np.testing.assert_allclose(normals, expected, atol=1e-12)
    return axis * 2 + (side > 0)


def volume_from_samples(cloud, area):
    """Divergence theorem: V = (1/3) * integral of p.n dA, estimated from area-uniform samples."""
    return area * np.mean(np.einsum("ij,ij->i", cloud.points, cloud.normals)) / 3


# ----------------------------------------------------------------------------- point-cloud readers


def test_xyz_with_tabs_normalises_normals(tmp_path):
    points, normals = sphere_cloud()
    path = write_rows(tmp_path / "sphere.xyz", np.hstack([points, 3.0 * normals]), separator="\t")
    cloud = load_point_cloud(path)
    assert cloud.dim == 3 and len(cloud) == 200 and cloud.source == str(path)
    assert cloud.points.dtype == np.float64 and not cloud.points.flags.writeable
    np.testing.assert_array_equal(cloud.points, points)
    np.testing.assert_allclose(cloud.normals, normals, atol=1e-15)


def test_txt_with_comments_and_blank_lines(tmp_path):
    points, normals = sphere_cloud()
    header = "# x y z nx ny nz\n\n"
    path = write_rows(tmp_path / "sphere.txt", np.hstack([points, normals]), separator="  ", header=header)
    path.write_text(path.read_text().replace("\n", "  # row comment\n", 3) + "# trailing comment\n")
    cloud = load_point_cloud(path)
    np.testing.assert_array_equal(cloud.points, points)


def test_txt_2d(tmp_path):
    points, normals = sphere_cloud(dim=2)
    cloud = load_point_cloud(write_rows(tmp_path / "circle.txt", np.hstack([points, normals]), separator=" "))
    assert cloud.dim == 2
    np.testing.assert_array_equal(cloud.points, points)


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_point_cloud(tmp_path, encoding):
    points, normals = sphere_cloud()
    colour = np.full((len(points), 1), 200.0)
    columns = [("x", "f8"), ("y", "f8"), ("z", "f8"), ("red", "u1"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    values = np.hstack([points, colour, normals])
    cloud = load_point_cloud(write_ply(tmp_path / "sphere.ply", columns, values, encoding))
    np.testing.assert_array_equal(cloud.points, points)
    # Normals went through float32 in the file.
    np.testing.assert_allclose(cloud.normals, normals, atol=1e-6)


def test_ply_2d_point_cloud(tmp_path):
    points, normals = sphere_cloud(dim=2)
    columns = [("x", "f8"), ("y", "f8"), ("nx", "f8"), ("ny", "f8")]
    cloud = load_point_cloud(write_ply(tmp_path / "circle.ply", columns, np.hstack([points, normals]), "ascii"))
    assert cloud.dim == 2
    np.testing.assert_array_equal(cloud.points, points)


def test_npz(tmp_path):
    points, normals = sphere_cloud()
    np.savez(tmp_path / "sphere.npz", points=points, normals=normals)
    cloud = load_point_cloud(tmp_path / "sphere.npz")
    np.testing.assert_array_equal(cloud.points, points)


@pytest.mark.parametrize("name", ["cloud.xyz", "cloud.npz"])
def test_save_round_trip_is_exact(tmp_path, name):
    points, normals = sphere_cloud()
    cloud = PointCloud(points, normals, "sphere")
    save_point_cloud(tmp_path / name, cloud)
    again = load_point_cloud(tmp_path / name)
    np.testing.assert_array_equal(again.points, cloud.points)
    np.testing.assert_array_equal(again.normals, cloud.normals)


def test_save_rejects_unknown_extension(tmp_path):
    with pytest.raises(InputError, match=r"out\.ply.*\.xyz, \.txt or \.npz"):
        save_point_cloud(tmp_path / "out.ply", PointCloud(*sphere_cloud()))


# ----------------------------------------------------------------------------- meshes


@pytest.mark.parametrize("style", ["plain", "v/vt/vn"])
def test_obj_cube_of_quads(tmp_path, style, caplog):
    path = write_obj(tmp_path / "cube.obj", CUBE_VERTICES, CUBE_QUADS, style)
    count = 60_000
    with caplog.at_level(logging.INFO, logger="drskel.io.clouds"):
        cloud = load_point_cloud(path, mesh_samples=count, seed=3)
    assert len(cloud) == count
    assert "flipping" not in caplog.text and "not a closed" not in caplog.text
    face = on_cube_surface(cloud.points, cloud.normals)
    per_face = np.bincount(face, minlength=6)
    sigma = np.sqrt(count * (1 / 6) * (5 / 6))
    assert np.all(np.abs(per_face - count / 6) < 5 * sigma), per_face
    # Within each face, both fan triangles get half the samples (uniform over the quad).
    on_top = cloud.points[face == 5]
    assert abs(np.mean(on_top[:, 0] > on_top[:, 1]) - 0.5) < 0.03


def test_inward_closed_mesh_is_flipped(tmp_path, caplog):
    path = write_obj(tmp_path / "inward.obj", CUBE_VERTICES, [quad[::-1] for quad in CUBE_QUADS])
    with caplog.at_level(logging.INFO, logger="drskel.io.clouds"):
        cloud = load_point_cloud(path, mesh_samples=2000)
    on_cube_surface(cloud.points, cloud.normals)
    assert "flipping its normals" in caplog.text and "inward.obj" in caplog.text


def test_open_mesh_wound_inward_is_diagnosed_and_flipped(tmp_path, caplog):
    # The cube without its top, wound inward: open, but its signed volume about its centre still says inward.
    inward_open = [quad[::-1] for quad in CUBE_QUADS if quad != [4, 5, 6, 7]]
    path = write_obj(tmp_path / "open.obj", CUBE_VERTICES, inward_open)
    with caplog.at_level(logging.INFO, logger="drskel.io.clouds"):
        cloud = load_point_cloud(path, mesh_samples=2000)
    outward = np.einsum("ij,ij->i", cloud.normals, cloud.points - 0.5) > 0
    assert np.all(outward)
    warning = next(r for r in caplog.records if r.levelno == logging.WARNING).getMessage()
    assert "open.obj is not a closed" in warning and "4 boundary edges (open)" in warning
    assert "faces wind inward" in warning and "flipping its normals outward" in warning


def test_open_mesh_wound_outward_is_accepted_with_a_warning(tmp_path, caplog):
    path = write_obj(tmp_path / "open.obj", CUBE_VERTICES, [quad for quad in CUBE_QUADS if quad != [4, 5, 6, 7]])
    with caplog.at_level(logging.WARNING, logger="drskel.io.clouds"):
        cloud = load_point_cloud(path, mesh_samples=2000)
    assert np.all(np.einsum("ij,ij->i", cloud.normals, cloud.points - 0.5) > 0)
    assert "4 boundary edges (open)" in caplog.text and "accepted with its stored, outward orientation" in caplog.text


def test_non_manifold_and_miswound_meshes_are_accepted_with_a_warning(tmp_path, caplog):
    # Two closed cubes sharing an edge-fin: a third quad on the edge (0, 1) makes it non-manifold.
    fin = np.vstack([CUBE_VERTICES, [[0, -1, 0], [1, -1, 0]]])
    path = write_obj(tmp_path / "fin.obj", fin, [*CUBE_QUADS, [0, 8, 9, 1]])
    with caplog.at_level(logging.WARNING, logger="drskel.io.clouds"):
        load_point_cloud(path, mesh_samples=2000)
    assert "fin.obj is not a closed" in caplog.text and "shared by more than two faces (non-manifold)" in caplog.text
    caplog.clear()
    miswound = [quad[::-1] if k == 0 else quad for k, quad in enumerate(CUBE_QUADS)]
    path = write_obj(tmp_path / "miswound.obj", CUBE_VERTICES, miswound)
    with caplog.at_level(logging.WARNING, logger="drskel.io.clouds"):
        load_point_cloud(path, mesh_samples=2000)
    assert "(inconsistent winding)" in caplog.text and "repair the mesh's orientation" in caplog.text


def test_near_degenerate_mesh_is_rejected_relative_to_its_size(tmp_path):
    # Collinear vertices at 0.1-spaced coordinates: float64 rounding leaves a total area of ~1e-15 (not 0).
    line = np.array([[0.1 * k, 0.2 * k, 0.3 * k] for k in range(6)])
    faces = [[k, k + 1, k + 2] for k in range(4)] + [[0, 2, 5], [1, 3, 5]]
    corners = line[np.array(faces)]
    assert np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1).sum() > 0
    path = write_obj(tmp_path / "line.obj", line, faces)
    with pytest.raises(InputError, match=r"line\.obj: degenerate mesh, its 6 triangles have a total area of .* of its "
                                         r"bounding-box diagonal squared \(below 1e-09: collinear"):
        load_point_cloud(path)
    # The tolerance is relative: the same cube at a micrometre scale reads.
    tiny = write_obj(tmp_path / "tiny.obj", CUBE_VERTICES * 1e-6, CUBE_QUADS)
    cloud = load_point_cloud(tiny, mesh_samples=2000)
    assert np.all(np.abs(cloud.points) <= 1e-6 + 1e-18)


def test_obj_polygon_fan(tmp_path):
    # A convex pentagon in z = 0 (area 2.5): samples inside, normals +z.
    pentagon = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [1, 2, 0], [0, 1, 0]], dtype=float)
    path = write_obj(tmp_path / "pentagon.obj", pentagon, [[0, 1, 2, 3, 4]])
    cloud = load_point_cloud(path, mesh_samples=30_000)
    np.testing.assert_allclose(cloud.normals, np.tile([0.0, 0.0, 1.0], (len(cloud), 1)), atol=1e-15)
    x, y = cloud.points[:, 0], cloud.points[:, 1]
    tol = 1e-12
    assert np.all((x >= -tol) & (y >= -tol) & (x - y <= 1 + tol) & (y - x <= 1 + tol) & (x + y <= 3 + tol))
    # Fan triangles (0,1,2), (0,2,3), (0,3,4) have areas 0.5, 1.5, 0.5: the middle one
    # (between the rays y = x/2 and y = 2x) holds 3/5 of the points.
    in_middle = (2 * y >= x) & (y <= 2 * x)
    assert abs(np.mean(in_middle) - 0.6) < 0.015


def test_stl_through_trimesh(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box.apply_translation((0.5, 0.5, 0.5))
    box.export(tmp_path / "box.stl")
    cloud = load_point_cloud(tmp_path / "box.stl", mesh_samples=6000)
    on_cube_surface(cloud.points, cloud.normals, tol=1e-6)  # STL stores float32
    assert abs(volume_from_samples(cloud, area=6.0) - 1.0) < 0.05


CUBE_TRIANGLES = [[q[0], q[1], q[2]] for q in CUBE_QUADS] + [[q[0], q[2], q[3]] for q in CUBE_QUADS]


def test_ply_mesh_without_normals(tmp_path):
    columns = [("x", "f8"), ("y", "f8"), ("z", "f8")]
    path = write_ply(tmp_path / "cube.ply", columns, CUBE_VERTICES, "ascii", faces=CUBE_TRIANGLES)
    cloud = load_point_cloud(path, mesh_samples=3000)
    on_cube_surface(cloud.points, cloud.normals)


def test_ply_mesh_with_vertex_normals_is_sampled_as_a_mesh(tmp_path, caplog):
    columns = [(name, "f8") for name in ("x", "y", "z", "nx", "ny", "nz")]
    values = np.hstack([CUBE_VERTICES, CUBE_VERTICES - 0.5])
    path = write_ply(tmp_path / "cube.ply", columns, values, "ascii", faces=CUBE_TRIANGLES)
    with caplog.at_level(logging.INFO, logger="drskel.io.clouds"):
        cloud = load_point_cloud(path, mesh_samples=3000)
    on_cube_surface(cloud.points, cloud.normals)
    assert "sampling the mesh rather than using its vertex normals" in caplog.text


@pytest.mark.parametrize("header", ["OFF\n# a square pyramid\n5 5 0\n", "OFF 5 5 0\n"])
def test_off_mixed_polygons(tmp_path, header):
    # Square pyramid: base quad (facing -z) and four triangles, apex (0.5, 0.5, 1); closed.
    (tmp_path / "pyramid.off").write_text(
        header + "0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 0.5 1\n"
        "4 0 3 2 1\n3 0 1 4\n3 1 2 4\n3 2 3 4\n3 3 0 4\n"
    )
    cloud = load_point_cloud(tmp_path / "pyramid.off", mesh_samples=20_000)
    outward = np.einsum("ij,ij->i", cloud.normals, cloud.points - [0.5, 0.5, 0.25])
    assert np.all(outward > 0)
    on_base = np.abs(cloud.points[:, 2]) < 1e-12
    slant_area = 4 * 0.5 * np.sqrt(1 + 0.25)
    assert abs(np.mean(on_base) - 1 / (1 + slant_area)) < 0.015
    assert abs(volume_from_samples(cloud, 1 + slant_area) - 1 / 3) < 0.01


def test_mesh_sampling_is_seeded(tmp_path):
    path = write_obj(tmp_path / "cube.obj", CUBE_VERTICES, CUBE_QUADS)
    first, again = (load_point_cloud(path, mesh_samples=500, seed=7) for _ in range(2))
    other = load_point_cloud(path, mesh_samples=500, seed=8)
    np.testing.assert_array_equal(first.points, again.points)
    np.testing.assert_array_equal(first.normals, again.normals)
    assert not np.array_equal(first.points, other.points)


def test_sample_mesh_helper():
    triangle = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    points, normals = sample_mesh(triangle, np.array([[0, 1, 2]]), 5000, np.random.default_rng(0))
    assert points.shape == normals.shape == (5000, 3)
    assert np.all(points[:, 0] + points[:, 1] <= 2 + 1e-12) and np.all(points[:, :2] >= 0)
    np.testing.assert_allclose(normals, np.tile([0.0, 0.0, 1.0], (5000, 1)))
    # Uniform over the triangle: the centroid of the samples is the triangle's.
    np.testing.assert_allclose(points.mean(axis=0), [2 / 3, 2 / 3, 0.0], atol=0.03)


# ----------------------------------------------------------------------------- normalisation


@pytest.mark.parametrize("dim", [2, 3])
def test_normalize_extent_and_round_trip(dim):
    points, normals = sphere_cloud(dim=dim)
    cloud = PointCloud(points, normals, "sphere")
    unit, norm = normalize(cloud, extent=0.7)
    low, high = unit.points.min(axis=0), unit.points.max(axis=0)
    np.testing.assert_allclose(low + high, 0.0, atol=1e-12)
    assert np.max(high - low) / 2 == pytest.approx(0.7, abs=1e-12)
    np.testing.assert_array_equal(unit.normals, cloud.normals)
    np.testing.assert_allclose(norm.from_unit(unit.points), points, rtol=0, atol=1e-12)
    np.testing.assert_allclose(norm.to_unit(points), unit.points, rtol=0, atol=1e-12)
    # Lengths scale by extent / largest half-extent, and back.
    radius_unit = norm.length_to_unit(2.0)
    half_extent = np.max(points.max(axis=0) - points.min(axis=0)) / 2
    assert radius_unit == pytest.approx(2.0 * 0.7 / half_extent, rel=1e-12)
    assert norm.length_from_unit(radius_unit) == pytest.approx(2.0, abs=1e-12)


def test_normalization_dict_round_trips(tmp_path):
    norm = Normalization(center=np.array([0.1, -2.0, 3.5]), scale=0.37)
    again = Normalization.from_dict(json.loads(json.dumps(norm.to_dict())))
    np.testing.assert_array_equal(again.center, norm.center)
    assert again.scale == norm.scale
    np.savez(tmp_path / "norm.npz", **norm.to_dict())
    with np.load(tmp_path / "norm.npz") as archive:
        from_npz = Normalization.from_dict(archive)
    np.testing.assert_array_equal(from_npz.center, norm.center)
    assert from_npz.scale == norm.scale


def test_normalization_rejects_bad_values():
    with pytest.raises(InputError, match="scale"):
        Normalization(center=np.zeros(3), scale=0.0)
    with pytest.raises(InputError, match="center"):
        Normalization(center=np.zeros(4), scale=1.0)
    with pytest.raises(InputError, match="missing"):
        Normalization.from_dict({"center": [0, 0, 0]})
    with pytest.raises(InputError, match=r"\(\.\.\., 3\)"):
        Normalization(center=np.zeros(3), scale=1.0).to_unit(np.zeros((4, 2)))


def test_normalize_rejects_bad_extent_and_single_point():
    cloud = PointCloud(*sphere_cloud())
    with pytest.raises(InputError, match="extent"):
        normalize(cloud, extent=1.5)
    with pytest.raises(InputError, match="coincide"):
        normalize(PointCloud(np.ones((5, 3)), np.ones((5, 3)), "dot"))


# ----------------------------------------------------------------------------- point-cloud validation


def test_point_cloud_validation():
    points, normals = sphere_cloud()
    with pytest.raises(InputError, match=r"shape \(N, 2\) or \(N, 3\)"):
        PointCloud(np.zeros((10, 4)), np.ones((10, 4)), "four-d")
    with pytest.raises(InputError, match="normals must have the shape"):
        PointCloud(points, normals[:-1], "short")
    normals = normals.copy()
    normals[[4, 9]] = 0.0
    with pytest.raises(InputError, match=r"zero normals at 2 rows \(0-based\): 4, 9"):
        PointCloud(points, normals, "zeros")


# ----------------------------------------------------------------------------- bad inputs


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match=r"nothere\.xyz: file not found"):
        load_point_cloud(tmp_path / "nothere.xyz")


def test_directory(tmp_path):
    (tmp_path / "dir.xyz").mkdir()
    with pytest.raises(InputError, match=r"dir\.xyz: is a directory"):
        load_point_cloud(tmp_path / "dir.xyz")


def test_unknown_extension(tmp_path):
    (tmp_path / "cloud.pcd").write_text("x")
    expected = r"cloud\.pcd: unknown extension '\.pcd'; supported: point clouds with normals \.xyz, \.txt.*meshes \.obj"
    with pytest.raises(InputError, match=expected):
        load_point_cloud(tmp_path / "cloud.pcd")


def test_points_without_normals(tmp_path):
    points, _ = sphere_cloud()
    path = write_rows(tmp_path / "bare.xyz", points)
    with pytest.raises(InputError, match=r"bare\.xyz: 3 columns.*needs normals.*or give a mesh"):
        load_point_cloud(path)


def test_wrong_column_count(tmp_path):
    path = write_rows(tmp_path / "five.xyz", np.ones((200, 5)))
    with pytest.raises(InputError, match=r"five\.xyz: 5 columns; expected 6"):
        load_point_cloud(path)


def test_ragged_columns_name_the_line(tmp_path):
    path = write_rows(tmp_path / "ragged.xyz", np.ones((200, 6)), header="# header\n")
    path.write_text(path.read_text() + "1 2 3 4 5\n")
    with pytest.raises(InputError, match=r"ragged\.xyz: line 202 has 5 columns but line 2 has 6"):
        load_point_cloud(path)


def test_non_numeric_token(tmp_path):
    path = write_rows(tmp_path / "words.xyz", np.ones((200, 6)))
    path.write_text(path.read_text() + "1 2 three 0 0 1\n")
    with pytest.raises(InputError, match=r"words\.xyz: line 201 is not numeric"):
        load_point_cloud(path)


def test_nan_rows_give_line_numbers(tmp_path):
    points, normals = sphere_cloud()
    values = np.hstack([points, normals])
    values[[3, 10], 1] = np.nan
    values[150, 5] = np.inf
    path = write_rows(tmp_path / "nan.xyz", values, header="# x y z nx ny nz\n")
    with pytest.raises(InputError, match=r"nan\.xyz: NaN or infinite values at 3 lines: 5, 12, 152"):
        load_point_cloud(path)


def test_nan_rows_list_the_first_few(tmp_path):
    points, normals = sphere_cloud()
    points[20:40] = np.nan
    np.savez(tmp_path / "nan.npz", points=points, normals=normals)
    expected = r"nan\.npz: NaN or infinite values at 20 rows \(0-based\): 20, 21, 22, 23, 24 and 15 more"
    with pytest.raises(InputError, match=expected):
        load_point_cloud(tmp_path / "nan.npz")


def test_zero_normals_give_line_numbers(tmp_path):
    points, normals = sphere_cloud()
    normals[7] = 0.0
    path = write_rows(tmp_path / "zero.xyz", np.hstack([points, normals]))
    with pytest.raises(InputError, match=r"zero\.xyz: zero normals at 1 line: 8;"):
        load_point_cloud(path)


def test_too_few_points(tmp_path):
    path = write_rows(tmp_path / "few.xyz", np.hstack(sphere_cloud(count=42)))
    with pytest.raises(InputError, match=rf"few\.xyz: only 42 points, at least {MIN_POINTS}"):
        load_point_cloud(path)


def test_mesh_samples_argument(tmp_path):
    path = write_obj(tmp_path / "cube.obj", CUBE_VERTICES, CUBE_QUADS)
    with pytest.raises(InputError, match="mesh_samples"):
        load_point_cloud(path, mesh_samples=10)


def test_binary_junk_as_text(tmp_path):
    (tmp_path / "junk.xyz").write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(InputError, match=r"junk\.xyz: not a text file"):
        load_point_cloud(tmp_path / "junk.xyz")


def test_npz_without_normals(tmp_path):
    np.savez(tmp_path / "bare.npz", points=np.zeros((200, 3)))
    expected = r"bare\.npz: no array 'normals' \(found \['points'\]\); this reader needs normals"
    with pytest.raises(InputError, match=expected):
        load_point_cloud(tmp_path / "bare.npz")


def test_not_an_npz(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"junk\.npz: not a readable \.npz"):
        load_point_cloud(tmp_path / "junk.npz")


def test_ply_without_normals_or_faces(tmp_path):
    points, _ = sphere_cloud()
    columns = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    path = write_ply(tmp_path / "bare.ply", columns, points, "binary_little_endian")
    with pytest.raises(InputError, match=r"bare\.ply: PLY vertices have no normals.*needs normals"):
        load_point_cloud(path)


def test_truncated_binary_ply(tmp_path):
    columns = [(name, "f4") for name in ("x", "y", "z", "nx", "ny", "nz")]
    path = write_ply(tmp_path / "cut.ply", columns, np.hstack(sphere_cloud()), "binary_little_endian")
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(InputError, match=r"cut\.ply: truncated, the header declares 200 vertices of 24 bytes"):
        load_point_cloud(path)


def test_not_a_ply(tmp_path):
    (tmp_path / "fake.ply").write_text("solid nothing\n")
    with pytest.raises(InputError, match=r"fake\.ply: not a PLY file"):
        load_point_cloud(tmp_path / "fake.ply")


def test_empty_mesh(tmp_path):
    path = write_obj(tmp_path / "empty.obj", CUBE_VERTICES, [])
    with pytest.raises(InputError, match=r"empty\.obj: empty mesh \(8 vertices, 0 faces\)"):
        load_point_cloud(path)
    (tmp_path / "empty.off").write_text("OFF\n0 0 0\n")
    with pytest.raises(InputError, match=r"empty\.off: empty mesh"):
        load_point_cloud(tmp_path / "empty.off")


def test_degenerate_mesh(tmp_path):
    collinear = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 3.0]])
    path = write_obj(tmp_path / "flat.obj", collinear, [[0, 1, 2], [1, 2, 3]])
    with pytest.raises(InputError, match=r"flat\.obj: degenerate mesh.*total area of 0,"):
        load_point_cloud(path)


def test_face_index_out_of_range(tmp_path):
    path = write_obj(tmp_path / "bad.obj", CUBE_VERTICES, [[0, 1, 8]])
    expected = r"bad\.obj: a face refers to vertex index 8 \(0-based\) but the mesh has 8 vertices"
    with pytest.raises(InputError, match=expected):
        load_point_cloud(path)


def test_malformed_off(tmp_path):
    (tmp_path / "short.off").write_text("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(InputError, match=r"short\.off: malformed OFF"):
        load_point_cloud(tmp_path / "short.off")


# ----------------------------------------------------------------------------- reference data


def test_reference_torus():
    # The first 500 rows of the reference torus (tab-separated, full precision), shipped in tests/data.
    cloud = load_point_cloud(DATA / "dtore_noise0.0_500.xyz")
    assert len(cloud) == 500 and cloud.dim == 3
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-12)
    # Tube around the circle of radius 0.75 in z = 0: the core lies inward along -n.
    core = np.linalg.norm(cloud.points[:, :2], axis=1)
    assert 0.75 - 0.25 - 1e-6 <= core.min() and core.max() <= 0.75 + 0.25 + 1e-6


def uv_sphere(rings=24, segments=48):
    """A closed sphere as a UV grid whose seam column and poles are duplicated vertices (as textured OBJs are)."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments + 1)  # phi = 0 and 2 pi: the seam, two vertices at one place
    t, p = np.meshgrid(theta, phi, indexing="ij")
    vertices = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    vertices[np.abs(vertices) < 1e-15] = 0.0  # the poles' copies coincide exactly
    index = np.arange((rings + 1) * (segments + 1)).reshape(rings + 1, segments + 1)
    a, b, c, d = index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]
    quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
    return vertices, [list(q) for q in quads]


def test_mesh_with_uv_seams_reads_as_closed(tmp_path, caplog):
    vertices, quads = uv_sphere()
    path = write_obj(tmp_path / "seams.obj", vertices, quads)
    with caplog.at_level(logging.INFO, logger="drskel.io.clouds"):
        cloud = load_point_cloud(path, mesh_samples=20_000)
    assert len(cloud) == 20_000 and "not a closed" not in caplog.text and "flipping" not in caplog.text
    # Outward normals (the grid winds counter-clockwise from outside) and points on the unit sphere.
    assert np.all(np.einsum("ij,ij->i", cloud.normals, cloud.points) > 0.99)
    np.testing.assert_allclose(np.linalg.norm(cloud.points, axis=1), 1.0, atol=0.01)
