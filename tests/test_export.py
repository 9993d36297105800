import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from drskel.io import atomic, ply
from drskel.skeleton import files as export
from drskel.skeleton.selection import Selection

SKEL7 = Path(__file__).resolve().parent / "data" / "skel7_groundtruth.obj"  # shipped (tests/data/README.md)


def skeleton(dim, rng):
    vertices = rng.uniform(-1, 1, (6, dim))
    radii = rng.uniform(0.01, 0.3, 6)
    return vertices, radii, np.array([[0, 1], [1, 2], [4, 5]]), np.array([[1, 2, 3], [2, 3, 4]])


def as_xyz(vertices):
    return np.column_stack([vertices, np.zeros((len(vertices), 3 - vertices.shape[1]))])


@pytest.mark.parametrize("dim", [2, 3])
def test_skeleton_ply_round_trip(tmp_path, dim):
    vertices, radii, edges, triangles = skeleton(dim, np.random.default_rng(dim))
    path = tmp_path / "skeleton.ply"
    export.write_skeleton_ply(path, vertices, radii, edges, triangles)
    mesh = export.read_skeleton_ply(path)
    np.testing.assert_allclose(mesh.vertices, as_xyz(vertices), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(mesh.radii, radii, rtol=1e-7)
    np.testing.assert_array_equal(mesh.edges, edges)
    np.testing.assert_array_equal(mesh.triangles, triangles)
    assert mesh.edges.dtype == np.int64 and mesh.vertices.dtype == np.float64


def test_skeleton_ply_header_is_plain(tmp_path):
    vertices, radii, edges, triangles = skeleton(3, np.random.default_rng(0))
    path = tmp_path / "skeleton.ply"
    export.write_skeleton_ply(path, vertices, radii, edges, triangles)
    header = path.read_bytes().split(b"end_header\n")[0].decode("ascii").splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    assert [line for line in header if not line.startswith("comment")][2:] == [
        "element vertex 6", "property double x", "property double y", "property double z", "property double radius",
        "element edge 3", "property int vertex1", "property int vertex2",
        "element face 2", "property list uchar int vertex_indices",
    ]
    assert len(path.read_bytes().split(b"end_header\n")[1]) == 6 * 32 + 3 * 8 + 2 * 13


def test_skeleton_ply_loads_in_trimesh(tmp_path):
    vertices, radii, edges, triangles = skeleton(3, np.random.default_rng(1))
    with_faces, edges_only = tmp_path / "faces.ply", tmp_path / "edges.ply"
    export.write_skeleton_ply(with_faces, vertices, radii, edges, triangles)
    export.write_skeleton_ply(edges_only, vertices, radii, edges, np.zeros((0, 3), int))
    # With faces trimesh builds a Trimesh (edges and radii stay in metadata['_ply_raw']) ...
    mesh = trimesh.load(with_faces, process=False)
    assert isinstance(mesh, trimesh.Trimesh)
    np.testing.assert_allclose(mesh.vertices, vertices, atol=1e-7)
    np.testing.assert_array_equal(mesh.faces, triangles)
    np.testing.assert_allclose(mesh.metadata["_ply_raw"]["vertex"]["data"]["radius"], radii, rtol=1e-7)
    # ... with edges only, a Path3D of polylines.
    path = trimesh.load(edges_only)
    assert isinstance(path, trimesh.path.Path3D)
    np.testing.assert_allclose(path.vertices, vertices, atol=1e-7)


def test_read_ply_reads_ascii(tmp_path):
    path = tmp_path / "ascii.ply"
    path.write_text("ply\nformat ascii 1.0\ncomment hand written\nelement vertex 3\nproperty float x\n"
                    "property float y\nproperty float z\nproperty float radius\nelement face 1\n"
                    "property list uchar int vertex_indices\nend_header\n"
                    "0 0 0 0.5\n1 0 0 0.25\n0 1 0 0.125\n3 0 1 2\n")
    mesh = export.read_skeleton_ply(path)
    np.testing.assert_array_equal(mesh.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(mesh.radii, [0.5, 0.25, 0.125])
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2]])
    assert mesh.edges.shape == (0, 2)


def test_read_ply_rejects_mixed_polygons_and_other_files(tmp_path):
    path = tmp_path / "mixed.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                    "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
                    "0 0 0\n1 0 0\n0 1 0\n1 1 0\n3 0 1 2\n4 0 1 3 2\n")
    with pytest.raises(ValueError, match="list lengths vary"):
        ply.read_ply(path)
    (tmp_path / "not.ply").write_text("hello")
    with pytest.raises(ValueError, match="not a PLY file"):
        ply.read_ply(tmp_path / "not.ply")
    path = tmp_path / "points.ply"
    export.write_points_ply(path, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="radius"):
        export.read_skeleton_ply(path)


def test_points_ply_with_properties(tmp_path):
    rng = np.random.default_rng(2)
    points = rng.uniform(size=(50, 2))
    normals = rng.normal(size=(50, 3))
    path = tmp_path / "candidates.ply"
    export.write_points_ply(path, points, radius=rng.uniform(size=50), grad_norm=np.ones(50, np.float32),
                            source=np.arange(50), inside=np.arange(50) % 2 == 0,
                            nx=normals[:, 0], ny=normals[:, 1], nz=normals[:, 2])
    vertex = ply.read_ply(path)["vertex"]
    assert list(vertex) == ["x", "y", "z", "radius", "grad_norm", "source", "inside", "nx", "ny", "nz"]
    samples = tmp_path / "samples.ply"
    export.write_points_ply(samples, points, normals=normals[:, :2])
    normals_2d = ply.read_ply(samples)["vertex"]
    assert list(normals_2d) == ["x", "y", "z", "nx", "ny", "nz"]
    np.testing.assert_allclose(normals_2d["ny"], normals[:, 1], rtol=1e-6)
    np.testing.assert_array_equal(normals_2d["nz"], 0)
    np.testing.assert_allclose(np.column_stack([vertex["x"], vertex["y"]]), points, rtol=1e-7)
    np.testing.assert_array_equal(vertex["z"], 0)
    np.testing.assert_array_equal(vertex["source"], np.arange(50))
    assert vertex["source"].dtype == np.int32 and vertex["inside"].dtype == np.uint8
    np.testing.assert_allclose(vertex["nz"], normals[:, 2], rtol=1e-6)
    assert isinstance(trimesh.load(path), trimesh.PointCloud)


def test_points_ply_rejects_bad_properties(tmp_path):
    with pytest.raises(ValueError, match="radius"):
        export.write_points_ply(tmp_path / "p.ply", np.zeros((3, 3)), radius=np.zeros(4))
    with pytest.raises(ValueError, match="x"):
        export.write_points_ply(tmp_path / "p.ply", np.zeros((3, 3)), x=np.zeros(3))
    with pytest.raises(ValueError, match="normals"):
        export.write_points_ply(tmp_path / "p.ply", np.zeros((3, 3)), normals=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="label"):
        export.write_points_ply(tmp_path / "p.ply", np.zeros((3, 3)), label=np.array(["a", "b", "c"]))
    assert not (tmp_path / "p.ply").exists()


@pytest.mark.parametrize("dim", [2, 3])
def test_skeleton_obj_round_trip_is_exact(tmp_path, dim):
    vertices, radii, edges, triangles = skeleton(dim, np.random.default_rng(10 + dim))
    path = tmp_path / "skeleton.obj"
    export.write_skeleton_obj(path, vertices, radii, edges, triangles)
    lines = path.read_text().splitlines()
    assert lines[1].startswith("v ") and len(lines[1].split()) == 5
    assert "l 1 2" in lines and "f 2 3 4" in lines
    mesh = export.read_skeleton_obj(path)
    np.testing.assert_array_equal(mesh.vertices, as_xyz(vertices))
    np.testing.assert_array_equal(mesh.radii, radii)
    np.testing.assert_array_equal(mesh.edges, edges)
    np.testing.assert_array_equal(mesh.triangles, triangles)


def test_read_skeleton_obj_handles_obj_variants(tmp_path):
    path = tmp_path / "variants.obj"
    path.write_text("# comment\no skeleton\nv 0 0 0 1\nv 1 0 0 2\nv 1 1 0 3  # trailing comment\nv 0 1 0 4\n"
                    "vn 0 0 1\nl 1 2 3\nl -1 -4\nf 1/1/1 2/2/2 3/3/3 4/4/4\n")
    mesh = export.read_skeleton_obj(path)
    np.testing.assert_array_equal(mesh.radii, [1, 2, 3, 4])
    np.testing.assert_array_equal(mesh.edges, [[0, 1], [1, 2], [3, 0]])
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("text, message", [
    ("v 0 0 0\n", r"bad\.obj:1: expected 'v x y z r'"),
    ("v 0 0 0 1\nl 1 5\n", r"bad\.obj:2: vertex index 5"),
    ("v 0 0 zero 1\n", r"bad\.obj:1: expected 'v x y z r' with 4 numbers"),
    ("v 0 0 0 1\nl 1 one\n", r"bad\.obj:2: 'one' is not a vertex index"),
])
def test_read_skeleton_obj_reports_bad_lines(tmp_path, text, message):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        export.read_skeleton_obj(path)


def test_read_the_skel7_ground_truth():
    mesh = export.read_skeleton_obj(SKEL7)
    assert mesh.vertices.shape == (27, 3) and mesh.edges.shape == (21, 2) and mesh.triangles.shape == (8, 3)
    np.testing.assert_array_equal(mesh.vertices[0], [1.721825, -1.241786, -0.502710])
    assert mesh.radii[0] == 0.3 and mesh.radii[4] == 0.7
    np.testing.assert_array_equal(mesh.edges[0], [1, 4])
    np.testing.assert_array_equal(mesh.triangles[0], [6, 25, 13])


def test_write_json_converts_numpy_dataclasses_and_paths(tmp_path):
    selection = Selection(indices=np.array([1, 4, 7]), status="Optimal", objective=3.0, bound=3.0, gap=0.0,
                          solver="highs", uncovered=np.zeros(0, np.int64), seconds=0.5)
    payload = {"selection": selection, "count": np.int64(3), "ratio": np.float32(0.5), "ok": np.bool_(True),
               "matrix": np.eye(2), "where": tmp_path / "x.ply", "missing": float("nan")}
    path = tmp_path / "report.json"
    atomic.write_json(path, payload)
    loaded = json.loads(path.read_text())
    assert loaded["selection"]["indices"] == [1, 4, 7] and loaded["selection"]["solver"] == "highs"
    assert loaded["count"] == 3 and loaded["ratio"] == 0.5 and loaded["ok"] is True
    assert loaded["matrix"] == [[1.0, 0.0], [0.0, 1.0]]
    assert loaded["where"] == str(tmp_path / "x.ply")
    assert math.isnan(loaded["missing"])


def leftovers(folder):
    return sorted(name for name in os.listdir(folder) if name.endswith(".tmp"))


def test_atomic_write_leaves_no_file_when_interrupted(tmp_path):
    path = tmp_path / "new.txt"
    with pytest.raises(RuntimeError, match="crash"):
        with atomic.atomic_write(path) as handle:
            handle.write("half of the contents")
            raise RuntimeError("crash")
    assert not path.exists()
    assert leftovers(tmp_path) == []


def test_atomic_write_keeps_the_old_file_when_a_writer_fails(tmp_path):
    path = tmp_path / "report.json"
    atomic.write_json(path, {"version": 1})
    before = path.read_bytes()
    # json.dump writes the first keys, then fails on the unencodable value.
    with pytest.raises(TypeError, match="cannot encode a object"):
        atomic.write_json(path, {"version": 2, "payload": list(range(1000)), "bad": object()})
    assert path.read_bytes() == before
    assert leftovers(tmp_path) == []


def test_atomic_write_replaces_and_sets_normal_permissions(tmp_path):
    path = tmp_path / "data.bin"
    path.write_bytes(b"old")
    with atomic.atomic_write(path, "wb") as handle:
        handle.write(b"new")
    assert path.read_bytes() == b"new"
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(FileNotFoundError, match="does not exist"):
        atomic.write_json(tmp_path / "missing" / "x.json", {})
    with pytest.raises(ValueError, match="mode"):
        with atomic.atomic_write(path, "a"):
            pass


def test_one_ply_reader_for_both_byte_orders_and_lists(tmp_path):
    """drskel.io.ply reads what write_ply writes, and the same data big-endian, lists included."""
    vertices, radii, edges, triangles = skeleton(3, np.random.default_rng(3))
    little = tmp_path / "little.ply"
    export.write_skeleton_ply(little, vertices, radii, edges, triangles)
    data = little.read_bytes()
    head, body = data.split(b"end_header\n")
    header = ply.read_header(little, data)
    converted = b""
    offset = 0
    for element in header.elements:
        fields = [(p.name + "_n", "<" + p.count_kind) if p.is_list else (p.name, "<" + p.kind) for p in element.properties]
        if element.name == "face":
            fields.append(("vertex_indices", "<i4", (3,)))
        dtype = np.dtype(fields)
        block = np.frombuffer(body, dtype, element.count, offset)
        offset += element.count * dtype.itemsize
        converted += block.astype(dtype.newbyteorder(">")).tobytes()
    big = tmp_path / "big.ply"
    big.write_bytes(head.replace(b"binary_little_endian", b"binary_big_endian") + b"end_header\n" + converted)
    for path in (little, big):
        mesh = export.read_skeleton_ply(path)
        np.testing.assert_allclose(mesh.vertices, vertices, rtol=1e-7, atol=1e-7)
        np.testing.assert_array_equal(mesh.triangles, triangles)
        np.testing.assert_array_equal(mesh.edges, edges)
    # read_elements stops after the element asked for: a broken element after it is not read.
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[:-5])
    assert set(ply.read_ply(cut, last="vertex")) == {"vertex"}
    with pytest.raises(ValueError, match=r"cut\.ply: truncated, the header declares 2 faces of 13 bytes"):
        ply.read_ply(cut)


@pytest.mark.parametrize("text, message", [
    ("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n", "declares 2 vertices, 1 follow"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1\n",
     "vertex lines must hold 2 numbers each"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\nabc\n", "numbers only"),
    ("ply\nformat binary 1.0\nelement vertex 1\nproperty float x\nend_header\n", "unreadable PLY header line"),
    ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "no 'end_header'"),
    ("ply\nelement vertex 1\nproperty float x\nend_header\n", "no 'format' line"),
])
def test_ply_reader_messages(tmp_path, text, message):
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        ply.read_ply(path)



def test_skeleton_ply_keeps_coordinates_far_from_the_origin(tmp_path):
    """Positions and radii are doubles: at a 1e6 offset float32 would snap them to 1/16 (radius errors of 0.03)."""
    offset = np.array([1e6, -2e6, 3e6])
    vertices = offset + np.array([[0.0, 0.0, 0.0], [0.123456789, 0.5, 0.25], [0.2, 0.7, 0.1]])
    radii = np.array([0.21, 0.2345678, 0.19])
    path = tmp_path / "skeleton.ply"
    export.write_skeleton_ply(path, vertices, radii, [[0, 1], [1, 2]], np.zeros((0, 3), np.int64))
    mesh = export.read_skeleton_ply(path)
    np.testing.assert_array_equal(mesh.vertices, vertices)
    np.testing.assert_array_equal(mesh.radii, radii)
    export.write_points_ply(tmp_path / "points.ply", vertices, radius=radii)
    assert b"property double x" in (tmp_path / "points.ply").read_bytes()[:400]
