"""The topology of a skeletal complex (vertices, edges, triangles): Betti numbers, degrees, branches.

* :func:`betti_numbers`: components and independent cycles (GF(2) homology), what the skeleton stage reports
  and the gap bridging tests;
* :func:`graph_structure` and :func:`vertex_degrees`: endpoints, junctions and branches of the 1-skeleton, for the
  curve skeleton and the end pruning;
* :func:`unique_edges`, :func:`triangle_sides`: the edge sets they share with the metrics of :mod:`drskel.eval`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from drskel.errors import InputError
from drskel.validate import as_cells


def unique_edges(edges: np.ndarray) -> np.ndarray:
    """Vertex pairs (anything of 2k ints) as (e, 2) int64 sorted, distinct (i < j) rows, loops (i, i) dropped."""
    edges = np.sort(np.asarray(edges, np.int64).reshape(-1, 2), axis=1)
    return np.unique(edges[edges[:, 0] != edges[:, 1]], axis=0)


def triangle_sides(triangles: np.ndarray) -> np.ndarray:
    """The three sides of each (t, 3) triangle as (3t, 2) edges, in triangle order."""
    return triangles[:, [0, 1, 1, 2, 0, 2]].reshape(-1, 2)


def sorted_sides(triangles: np.ndarray) -> np.ndarray:
    """:func:`triangle_sides` with each side's two vertices in increasing order (as edges are stored)."""
    return np.sort(triangle_sides(triangles), axis=1)


def _gf2_rank(columns: list[int]) -> int:
    """Rank over GF(2) of a matrix whose columns are bit masks (Python ints)."""
    pivots: dict[int, int] = {}
    for column in columns:
        while column:
            pivot = column.bit_length() - 1
            if pivot not in pivots:
                pivots[pivot] = column
                break
            column ^= pivots[pivot]
    return len(pivots)


def betti_numbers(n_vertices: int, edges, triangles) -> tuple[int, int]:
    """Betti numbers ``(b0, b1)`` of a simplicial 2-complex, over GF(2).

    The complex is the closure of the input: triangle sides count as edges even when
    ``edges`` omits them; duplicate cells count once. ``b0`` is the number of connected
    components (isolated vertices included); ``b1 = E - rank d1 - rank d2`` with
    ``rank d1 = V - b0`` and ``rank d2`` the GF(2) rank of the edge-triangle boundary
    matrix, computed by column elimination on bit masks.

    Parameters
    ----------
    n_vertices : int
        Number of vertices V.
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int

    Returns
    -------
    tuple[int, int]
        ``(b0, b1)``.
    """
    if int(n_vertices) != n_vertices or n_vertices < 0:
        raise InputError(f"n_vertices: expected a non-negative integer, got {n_vertices!r}")
    n_vertices = int(n_vertices)
    edges = as_cells(edges, 2, n_vertices, "edges")
    triangles = np.unique(np.sort(as_cells(triangles, 3, n_vertices, "triangles"), axis=1), axis=0)
    triangles = triangles[(triangles[:, 0] != triangles[:, 1]) & (triangles[:, 1] != triangles[:, 2])]
    complex_edges = unique_edges(np.vstack([edges, triangle_sides(triangles)]))
    adjacency = scipy.sparse.coo_matrix((np.ones(len(complex_edges)), (complex_edges[:, 0], complex_edges[:, 1])),
                                        shape=(n_vertices, n_vertices))
    b0 = int(scipy.sparse.csgraph.connected_components(adjacency, directed=False)[0]) if n_vertices else 0
    keys = complex_edges[:, 0] * n_vertices + complex_edges[:, 1]
    sides = triangle_sides(triangles).reshape(-1, 3, 2)
    side_index = np.searchsorted(keys, sides[..., 0] * n_vertices + sides[..., 1])
    masks = [(1 << int(e0)) | (1 << int(e1)) | (1 << int(e2)) for e0, e1, e2 in side_index]
    rank_d2 = _gf2_rank(masks)
    return b0, len(complex_edges) - (n_vertices - b0) - rank_d2


def vertex_degrees(n_vertices: int, edges, triangles=()) -> np.ndarray:
    """Degree of every vertex in the 1-skeleton of a complex (triangle sides included).

    Parameters
    ----------
    n_vertices : int
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int

    Returns
    -------
    numpy.ndarray, shape (n_vertices,), int64
        Number of distinct neighbours of each vertex (duplicate cells count once).
    """
    edges = as_cells(edges, 2, n_vertices, "edges")
    triangles = as_cells(triangles, 3, n_vertices, "triangles")
    complex_edges = unique_edges(np.vstack([edges, triangle_sides(triangles)]))
    return np.bincount(complex_edges.ravel(), minlength=n_vertices).astype(np.int64)


@dataclasses.dataclass(frozen=True)
class GraphStructure:
    """Endpoints, junctions and branches of a skeleton graph.

    Attributes
    ----------
    endpoints : numpy.ndarray, shape (k,), int64
        Vertices of degree 0 or 1 (an isolated vertex, e.g. the axis of a round dot, is
        one endpoint).
    junctions : numpy.ndarray, shape (j,), int64
        Vertices of degree 3 or more.
    branches : tuple of numpy.ndarray
        Each branch as its (m,) int64 vertex path: a maximal chain through degree-2
        vertices between two endpoints or junctions (both ends included), a cycle of
        degree-2 vertices alone (first vertex repeated at the end), or an isolated vertex.
    """

    endpoints: np.ndarray
    junctions: np.ndarray
    branches: tuple


def graph_structure(n_vertices: int, edges, triangles=()) -> GraphStructure:
    """Endpoints, junctions and branches of the 1-skeleton of a complex.

    Parameters
    ----------
    n_vertices : int
    edges : array_like, shape (e, 2), int
    triangles : array_like, shape (t, 3), int
        Their sides count as edges (a triangle of a 2D skeletal mesh is a small junction).

    Returns
    -------
    GraphStructure
    """
    edges = as_cells(edges, 2, n_vertices, "edges")
    triangles = as_cells(triangles, 3, n_vertices, "triangles")
    complex_edges = unique_edges(np.vstack([edges, triangle_sides(triangles)]))
    neighbours: list[list[int]] = [[] for _ in range(n_vertices)]
    for a, b in complex_edges.tolist():
        neighbours[a].append(b)
        neighbours[b].append(a)
    degree = np.array([len(n) for n in neighbours], dtype=np.int64)
    is_node = degree != 2
    walked: set[tuple[int, int]] = set()
    branches = []

    def walk(start: int, first: int) -> list[int]:
        path, previous, current = [start, first], start, first
        walked.add((min(start, first), max(start, first)))
        while not is_node[current] and current != start:
            following = next(v for v in neighbours[current] if v != previous)
            walked.add((min(current, following), max(current, following)))
            previous, current = current, following
            path.append(current)
        return path

    for node in np.flatnonzero(is_node).tolist():
        if degree[node] == 0:
            branches.append(np.array([node], dtype=np.int64))
        for first in neighbours[node]:
            if (min(node, first), max(node, first)) not in walked:
                branches.append(np.array(walk(node, first), dtype=np.int64))
    for vertex in np.flatnonzero(~is_node).tolist():
        first = neighbours[vertex][0]
        if (min(vertex, first), max(vertex, first)) not in walked:
            branches.append(np.array(walk(vertex, first), dtype=np.int64))
    return GraphStructure(endpoints=np.flatnonzero(degree <= 1).astype(np.int64),
                          junctions=np.flatnonzero(degree >= 3).astype(np.int64), branches=tuple(branches))
