"""gmsh meshes of sphere configurations: OpenCASCADE booleans, periodic faces, graded sizes.

The only module of ``meshes`` that imports gmsh. :func:`build_mesh` turns a
:class:`~meshes.spheres.SphereConfiguration` into ``<out_dir>/<name>.msh`` (gmsh 4.1, read into
dolfinx by :func:`meshes.dolfinx_io.read_dolfinx_mesh`) and ``<out_dir>/<name>.json``, the record
the DNS and every later check rely on. Lengths are in units of the sphere radius a.

Physical groups follow :mod:`meshes.tags`: FLUID for the volume, ``sphere_tag(i)`` for all surface
pieces of sphere i and its periodic images, X_MIN..Z_MAX for the box faces (periodic faces, or the
duct's lateral faces), INLET/OUTLET at x = 0 / x = L of the duct and the tube, TUBE_WALL.
"""
from __future__ import annotations

import json
import math
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import gmsh
import numpy as np

from . import tags
from vesuspend.provenance import atomic_write_json, provenance
from .spheres import AXES, SphereConfiguration, minimum_image, pair_gaps, periodic_shifts, validate

#: Growth of the element size away from a sphere surface (size per unit distance).
DEFAULT_GROWTH = 0.5
#: A gap narrower than h_sphere is refined down to max(gap, h_sphere * GAP_SIZE_FLOOR).
GAP_SIZE_FLOOR = 0.2
_PLANE_TOL = 1e-6


class MeshingError(ValueError):
    """Mesh sizes that cannot be used, or a geometry gmsh fails on; the message names the cause."""


@dataclass
class MeshRecord:
    """What :func:`build_mesh` wrote: the ``.msh`` path, the ``.json`` path and the record itself
    (also readable as ``record["key"]``)."""

    msh_path: Path
    json_path: Path
    record: dict

    def __getitem__(self, key):
        return self.record[key]


# --------------------------------------------------------------------------- geometry

def _sphere_copies(config: SphereConfiguration):
    """(sphere index, centre, radius) of every sphere and periodic image that cuts the domain."""
    copies = []
    for i, (c, r, images) in enumerate(zip(config.centres, config.radii, config.images())):
        copies.append((i, c, r))
        copies.extend((i, c + np.asarray(t), r) for t in images)
    return copies


#: Candidate directions of a sphere's parametrisation poles: axes, face and body diagonals.
_POLE_AXES = [np.array(v, float) / np.linalg.norm(v) for v in
              [(0, 0, 1), (1, 0, 0), (0, 1, 0), (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
               (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)]]


def _pole_axis(c, r, box_min, box_max) -> np.ndarray:
    """Pole direction that keeps the sphere's two parametrisation poles farthest from the box
    planes cutting it: a trimming curve through a pole (a sphere centred on a face, cut along a
    great circle through its poles) makes every gmsh 2D algorithm fail or abort."""
    planes = [(k, p) for k in range(3) for p in (box_min[k], box_max[k]) if abs(c[k] - p) < r]
    if not planes:
        return _POLE_AXES[0]
    return max(_POLE_AXES, key=lambda d: min(abs(c[k] + sign * r * d[k] - p) for k, p in planes for sign in (-1, 1)))


def _build_geometry(config: SphereConfiguration, copies) -> list[int]:
    """The fluid volume (OCC): the box or tube minus every sphere copy. Returns volume tags."""
    occ = gmsh.model.occ
    if config.kind == "tube":
        R = config.tube_radius
        domain = occ.addCylinder(0.0, 0.0, 0.0, config.tube_length, 0.0, 0.0, R)
    else:
        domain = occ.addBox(*config.box_min, *config.box_lengths)
    balls = []
    for _, c, r in copies:
        ball = occ.addSphere(*c, r)
        axis = _pole_axis(c, r, config.box_min, config.box_max)
        if axis[2] < 1.0:
            # turn the sphere's parametrisation poles (its local z axis) onto ``axis``
            occ.rotate([(3, ball)], *c, *np.cross([0.0, 0.0, 1.0], axis), math.acos(axis[2]))
        balls.append((3, ball))
    fluid, _ = occ.cut([(3, domain)], balls, removeObject=True, removeTool=True)
    return [t for d, t in fluid if d == 3]


def _centre_points(config: SphereConfiguration, h_bulk: float, growth: float) -> dict:
    """Free OCC points at every sphere centre and periodic copy whose graded zone reaches the box,
    grouped by radius, for the size field (they lie inside the spheres, outside the fluid)."""
    reach = max(h_bulk, 1e-9) / growth
    lo, hi = config.box_min, config.box_max
    points: dict[float, list[int]] = {}
    for c, r in zip(config.centres, config.radii):
        for s in periodic_shifts(config.box_lengths, config.periodic_mask):
            p = c + s
            if np.linalg.norm(np.maximum(lo - p, 0) + np.maximum(p - hi, 0)) < r + reach:
                points.setdefault(float(r), []).append(gmsh.model.occ.addPoint(*p))
    return points


def _on_plane(bbox, k: int, value: float, scale: float) -> bool:
    return abs(bbox[k] - value) < _PLANE_TOL * scale and abs(bbox[k + 3] - value) < _PLANE_TOL * scale


def _classify_surfaces(config: SphereConfiguration, copies) -> dict:
    """Group the boundary surfaces: sphere pieces by sphere index, box faces by tag."""
    scale = float(np.max(np.abs(np.concatenate([config.box_min, config.box_max])))) + 1.0
    spheres: dict[int, list[int]] = {i: [] for i in range(config.ns)}
    faces: dict[int, list[int]] = {}
    centres = np.array([c for _, c, _ in copies])
    radii = np.array([r for _, _, r in copies])
    owner = [i for i, _, _ in copies]
    for _, s in gmsh.model.getEntities(2):
        kind = gmsh.model.getType(2, s)
        if kind == "Sphere":
            # a point of the underlying sphere surface identifies which copy this piece belongs to
            lo, hi = gmsh.model.getParametrizationBounds(2, s)
            p = np.asarray(gmsh.model.getValue(2, s, list(0.5 * (np.asarray(lo) + np.asarray(hi)))))
            miss = np.abs(np.linalg.norm(centres - p, axis=1) - radii)
            spheres[owner[int(np.argmin(miss))]].append(s)
            continue
        if kind == "Cylinder":
            faces.setdefault(tags.TUBE_WALL, []).append(s)
            continue
        bbox = gmsh.model.getBoundingBox(2, s)
        tag = None
        for k, ax in enumerate(AXES):
            for side, value in enumerate((config.box_min[k], config.box_max[k])):
                if _on_plane(bbox, k, value, scale):
                    tag = _face_tag(config, ax, side)
        if tag is None:
            raise MeshingError(f"surface {s} of type {kind} is neither a sphere nor a box face: the boolean failed")
        faces.setdefault(tag, []).append(s)
    return {"spheres": spheres, "faces": faces}


def _face_tag(config: SphereConfiguration, axis: str, side: int) -> int:
    """Physical tag of a box face: INLET/OUTLET across x for the duct and tube, else X_MIN..Z_MAX."""
    if axis == "x" and config.kind in ("duct", "tube"):
        return (tags.INLET, tags.OUTLET)[side]
    return tags.PERIODIC_PAIRS[axis][side]


def _set_periodic(config: SphereConfiguration, faces: dict) -> None:
    """Make each max face the periodic copy of its min face (mesh copied, nodes identical)."""
    for k, ax in enumerate(AXES):
        if ax not in config.periodic:
            continue
        t_min, t_max = tags.PERIODIC_PAIRS[ax]
        length = float(config.box_lengths[k])
        affine = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
        affine[4 * k + 3] = length
        masters = {s: np.asarray(gmsh.model.getBoundingBox(2, s)) for s in faces.get(t_min, [])}
        for s in faces.get(t_max, []):
            box = np.asarray(gmsh.model.getBoundingBox(2, s))
            box[[k, k + 3]] -= length
            match = [m for m, mb in masters.items() if np.allclose(mb, box, atol=1e-5 * (1 + length))]
            if len(match) != 1:
                raise MeshingError(f"face {s} on {ax}_max has no unique periodic partner on {ax}_min "
                                   f"(found {len(match)}): the geometry is not periodic along {ax}")
            gmsh.model.mesh.setPeriodic(2, [s], match, affine)


# --------------------------------------------------------------------------- mesh sizes

def _narrow_gaps(config: SphereConfiguration, h_sphere: float):
    """Where the mesh must be finer than h_sphere: (point, gap width, curvature radius) of each
    sphere pair, sphere-image pair and sphere-face pair closer than h_sphere. For a pair of spheres
    the separation grows as rho^2/a with the distance rho from the line of centres; for a sphere and
    a plane face as rho^2/(2a)."""
    spots = []
    L = config.box_lengths
    mask = config.periodic_mask
    shifts = periodic_shifts(L, mask)
    if config.ns > 1:
        gaps, (ii, jj), _ = pair_gaps(config.centres, config.radii, L, mask)
        for g, i, j in zip(gaps, ii, jj):
            if g >= h_sphere:
                continue
            d = config.centres[j] - config.centres[i]
            d = minimum_image(d, L, mask)
            ri, rj = config.radii[i], config.radii[j]
            mid = config.centres[i] + d / np.linalg.norm(d) * (ri + 0.5 * g)
            spots.extend((mid + s, g, min(ri, rj)) for s in shifts)
    for c, r in zip(config.centres, config.radii):
        for s in shifts:
            cc = c + s
            for k in range(3):
                if config.kind == "tube" and k:
                    continue
                for plane in (config.box_min[k], config.box_max[k]):
                    g = abs(cc[k] - plane) - r
                    if 0 < g < h_sphere:
                        p = cc.copy()
                        p[k] = plane
                        spots.append((p, g, 2 * r))
    # a sphere close to its own image across a short periodic side, as in a dense simple cubic cell
    for c, r in zip(config.centres, config.radii):
        for k in np.flatnonzero(mask):
            g = L[k] - 2 * r
            if g < h_sphere:
                for sign in (-1, 1):
                    p = c.copy()
                    p[k] += sign * (r + 0.5 * g)
                    spots.extend((p + s, g, r) for s in shifts)
    # keep spots whose refinement ball reaches the domain
    lo, hi = config.box_min, config.box_max
    kept = []
    for p, g, rc in spots:
        reach = math.sqrt(rc * h_sphere)
        outside = np.maximum(lo - p, 0) + np.maximum(p - hi, 0)
        if np.linalg.norm(outside) < reach:
            kept.append((p, g, rc))
    return kept


def _graded(in_field: int, distance_at_surface: float, h_surface: float, h_bulk: float, growth: float) -> int:
    """Threshold on ``in_field`` (a distance): h_surface where it equals ``distance_at_surface``,
    growing by ``growth`` per unit length to h_bulk."""
    f = gmsh.model.mesh.field
    thr = f.add("Threshold")
    f.setNumber(thr, "InField", in_field)
    f.setNumber(thr, "SizeMin", h_surface)
    f.setNumber(thr, "SizeMax", h_bulk)
    f.setNumber(thr, "DistMin", distance_at_surface)
    f.setNumber(thr, "DistMax", distance_at_surface + max(h_bulk - h_surface, 0.0) / growth + 1e-12)
    return thr


def _size_field(config: SphereConfiguration, groups: dict, h_sphere: float, h_bulk: float, growth: float) -> dict:
    """Background size: h_sphere on sphere surfaces growing linearly (``growth`` per unit length)
    to h_bulk, finer balls in narrow gaps, and on a tube wall the sphere's angular resolution
    (h_sphere R / a). Returns what was set, for the record.

    The distance to a sphere surface is the distance to its centre minus its radius, exact;
    gmsh's sampled distance to trimmed OCC surfaces misses small sphere caps.
    """
    f = gmsh.model.mesh.field
    fields = []
    for radius, points in groups["centre_points"].items():
        dist = f.add("Distance")
        f.setNumbers(dist, "PointsList", points)
        fields.append(_graded(dist, radius, h_sphere, h_bulk, growth))
    info = {"growth": growth, "gap_size_floor": GAP_SIZE_FLOOR}
    if config.kind == "tube":
        R = config.tube_radius
        h_wall = min(h_bulk, h_sphere * R / config.radius)
        wall = f.add("MathEval")
        f.setString(wall, "F", f"{R!r} - Sqrt(y*y + z*z)")
        fields.append(_graded(wall, 0.0, h_wall, h_bulk, growth))
        info["h_wall"] = h_wall
    spots = _narrow_gaps(config, h_sphere)
    for p, g, rc in spots:
        h_gap = max(g, GAP_SIZE_FLOOR * h_sphere)
        r_in = math.sqrt(rc * max(g, 1e-3 * h_sphere))
        r_out = math.sqrt(rc * h_sphere)
        slope = (h_sphere - h_gap) / max(r_out - r_in, 1e-9)
        ball = f.add("Ball")
        f.setNumber(ball, "Radius", r_in)
        f.setNumber(ball, "Thickness", (h_bulk - h_gap) / max(slope, 1e-9))
        f.setNumber(ball, "VIn", h_gap)
        f.setNumber(ball, "VOut", h_bulk)
        for name, x in zip(("XCenter", "YCenter", "ZCenter"), p):
            f.setNumber(ball, name, float(x))
        fields.append(ball)
    use_only_size_fields(fields)
    info["gap_refinements"] = len(spots)
    return info


def use_only_size_fields(fields: list[int]) -> None:
    """Make the minimum of the gmsh size ``fields`` the only source of element sizes (no sizes
    from points, curvature or extension from the boundary)."""
    f = gmsh.model.mesh.field
    total = f.add("Min")
    f.setNumbers(total, "FieldsList", fields)
    f.setAsBackgroundMesh(total)
    for option in ("MeshSizeExtendFromBoundary", "MeshSizeFromPoints", "MeshSizeFromCurvature"):
        gmsh.option.setNumber(f"Mesh.{option}", 0)


# --------------------------------------------------------------------------- diagnostics

def _mesh_arrays():
    """All nodes (tag -> row), their coordinates, and the tetrahedra as node rows."""
    node_tags, coords, _ = gmsh.model.mesh.getNodes()
    coords = coords.reshape(-1, 3)
    row = np.full(int(node_tags.max()) + 1, -1, dtype=np.int64)
    row[node_tags.astype(np.int64)] = np.arange(len(node_tags))
    return row, coords


def _simplices(row, dim: int, entities) -> np.ndarray:
    """Linear triangles (dim 2) or tetrahedra (dim 3) of the given entities, as node rows."""
    gmsh_type, n = {2: (2, 3), 3: (4, 4)}[dim]
    blocks = []
    for e in entities:
        types, _, nodes = gmsh.model.mesh.getElements(dim, e)
        blocks += [row[nd.astype(np.int64)].reshape(-1, n) for t, nd in zip(types, nodes) if t == gmsh_type]
    return np.concatenate(blocks) if blocks else np.zeros((0, n), dtype=np.int64)


def _triangles(row, surfaces) -> np.ndarray:
    return _simplices(row, 2, surfaces)


def _tet_mean_ratio(x: np.ndarray) -> np.ndarray:
    """Mean-ratio quality 12 (3 V)^(2/3) / sum of squared edge lengths: 1 for a regular tetrahedron."""
    e = [x[:, j] - x[:, i] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]
    vol = np.abs(np.einsum("ij,ij->i", e[0], np.cross(e[1], e[2]))) / 6.0
    return 12.0 * (3.0 * vol) ** (2.0 / 3.0) / sum(np.einsum("ij,ij->i", v, v) for v in e)


def _periodic_mismatch(config, coords, row, faces) -> dict:
    """Per periodic axis: nodes and triangles on each face, and the largest distance between a
    translated min-face node (triangle centroid) and the nearest max-face one, both ways. Matching
    triangles mean matching edges, so P2 mid-edge dofs pair up too."""
    from scipy.spatial import cKDTree

    def two_way(a, b):
        if not (len(a) and len(b)):
            return math.inf
        return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))

    out = {}
    for k, ax in enumerate(AXES):
        if ax not in config.periodic:
            continue
        shift = np.zeros(3)
        shift[k] = config.box_lengths[k]
        tri_min, tri_max = (_triangles(row, faces.get(t, [])) for t in tags.PERIODIC_PAIRS[ax])
        nodes_min, nodes_max = coords[np.unique(tri_min)] + shift, coords[np.unique(tri_max)]
        out[ax] = {"nodes_min": len(nodes_min), "nodes_max": len(nodes_max),
                   "max_distance": two_way(nodes_min, nodes_max),
                   "triangles_min": len(tri_min), "triangles_max": len(tri_max),
                   "max_triangle_distance": two_way(coords[tri_min].mean(axis=1) + shift,
                                                    coords[tri_max].mean(axis=1))}
    return out


def _diagnostics(config, volumes, groups) -> dict:
    row, coords = _mesh_arrays()
    tets = _simplices(row, 3, volumes)
    if len(tets) == 0:
        raise MeshingError("gmsh produced no tetrahedra: the fluid volume could not be meshed")
    x = coords[tets]
    vol = np.abs(np.einsum("ij,ij->i", x[:, 1] - x[:, 0], np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]))) / 6.0
    quality = _tet_mean_ratio(x)
    areas = []
    for i in range(config.ns):
        tri = coords[_triangles(row, groups["spheres"][i])]
        areas.append(float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()))
    exact = 4.0 * math.pi * config.radii ** 2
    rel_area = np.asarray(areas) / exact - 1.0
    n_triangles = {str(t): int(len(_triangles(row, s))) for t, s in groups["faces"].items()}
    n_triangles["spheres"] = int(sum(len(_triangles(row, s)) for s in groups["spheres"].values()))
    return {
        "V_fluid_mesh": float(vol.sum()),
        "sphere_area_mesh": areas,
        "sphere_area_rel_error_max": float(np.abs(rel_area).max()),
        "n_nodes": int(len(np.unique(tets))),
        "n_tetrahedra": int(len(tets)),
        "n_triangles": n_triangles,
        "quality": {"measure": "tetrahedron mean ratio (1 = regular)", "min": float(quality.min()),
                    "mean": float(quality.mean()), "p01": float(np.percentile(quality, 1)),
                    "fraction_below_0.1": float(np.mean(quality < 0.1))},
        "periodic_match": _periodic_mismatch(config, coords, row, groups["faces"]),
    }


# --------------------------------------------------------------------------- driver

#: gmsh 2D algorithms tried in turn, each in a fresh gmsh session (6 Frontal-Delaunay, the fastest on
#: fine spheres; 5 Delaunay; 1 MeshAdapt). With a face curve through a sphere's parametrisation
#: pole (see _pole_axis) each of them left a sphere cap as a flat disk of boundary nodes, without a
#: warning, or aborted the process when edge recovery split a periodic curve. So every surface mesh
#: is checked, and each attempt runs in a child process.
SURFACE_ALGORITHMS = {6: "Frontal-Delaunay", 5: "Delaunay", 1: "MeshAdapt"}


class _RetryableMeshingError(MeshingError):
    """This surface algorithm failed on this geometry; another one may not."""


def _flat_sphere_pieces(config: SphereConfiguration, groups: dict, h_sphere: float) -> list[int]:
    """Spheres whose surface mesh strays from the sphere: a triangle whose centroid lies deeper
    than 1.5 h^2 / r inside (an inscribed triangle of edge e sits e^2 / (6 r) deep, and edges on a
    sphere stay below 3 h)."""
    row, coords = _mesh_arrays()
    bad = []
    copies = _sphere_copies(config)
    for i, pieces in groups["spheres"].items():
        centroid = coords[_triangles(row, pieces)].mean(axis=1)
        r = config.radii[i]
        own = np.array([c for j, c, _ in copies if j == i])
        depth = r - np.min(np.linalg.norm(centroid[:, None, :] - own[None, :, :], axis=2), axis=1)
        if depth.max() > 1.5 * h_sphere ** 2 / r:
            bad.append(i)
    return bad


def _generate(config: SphereConfiguration, groups: dict, h_sphere: float, algorithm: int, progress) -> None:
    """Surface mesh with ``algorithm`` (checked), then the volume mesh."""
    gmsh.option.setNumber("Mesh.Algorithm", algorithm)
    progress(f"surface mesh ({SURFACE_ALGORITHMS.get(algorithm, algorithm)})")
    gmsh.model.mesh.generate(2)
    bad = _flat_sphere_pieces(config, groups, h_sphere)
    if bad:
        raise _RetryableMeshingError(f"the surface of sphere(s) {bad[:5]} came out flat")
    progress("volume mesh")
    gmsh.model.mesh.generate(3)
    # the free centre points only served the size field; dolfinx needs node tags 1..N
    gmsh.model.removeEntities([(0, p) for points in groups["centre_points"].values() for p in points])
    gmsh.model.mesh.renumberNodes()
    gmsh.model.mesh.renumberElements()


def _physical_groups(volumes, groups) -> None:
    model = gmsh.model
    model.setPhysicalName(3, model.addPhysicalGroup(3, volumes, tags.FLUID), "fluid")
    for i, surfaces in groups["spheres"].items():
        model.setPhysicalName(2, model.addPhysicalGroup(2, surfaces, tags.sphere_tag(i)), f"sphere_{i}")
    names = {tags.X_MIN: "x_min", tags.X_MAX: "x_max", tags.Y_MIN: "y_min", tags.Y_MAX: "y_max",
             tags.Z_MIN: "z_min", tags.Z_MAX: "z_max", tags.INLET: "inlet", tags.OUTLET: "outlet",
             tags.TUBE_WALL: "tube_wall"}
    for tag, surfaces in sorted(groups["faces"].items()):
        model.setPhysicalName(2, model.addPhysicalGroup(2, surfaces, tag), names[tag])


def _check_sizes(config: SphereConfiguration, h_sphere: float, h_bulk: float, growth: float) -> None:
    a = float(config.radii.min())
    if not (isinstance(h_sphere, (int, float)) and 0.0 < h_sphere <= a):
        raise MeshingError(f"h_sphere must be in (0, {a:.4g}] (units of a), got {h_sphere}")
    if not (isinstance(h_bulk, (int, float)) and h_sphere <= h_bulk <= float(config.box_lengths.max())):
        raise MeshingError(f"h_bulk must be in [h_sphere = {h_sphere:.4g}, {config.box_lengths.max():.4g}] "
                           f"(units of a), got {h_bulk}")
    if not growth > 0:
        raise MeshingError(f"growth must be > 0, got {growth}")
    if h_sphere < 0.01 * a:
        raise MeshingError(f"h_sphere = {h_sphere} is below 0.01 a: the mesh would be impractically large")


def _mesh_attempt(config: SphereConfiguration, h_sphere: float, h_bulk: float, growth: float, algorithm: int,
                  msh_path: str, verbose: bool, progress) -> dict:
    """One gmsh session: geometry, periodicity, sizes, mesh with ``algorithm``, checks; writes the
    mesh to ``msh_path`` and returns the record (without provenance and wall time)."""
    gmsh.initialize(["gmsh"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 1 if verbose else 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.logger.start()
        gmsh.model.add(config.kind)
        copies = _sphere_copies(config)
        try:
            progress(f"geometry: {config.ns} spheres, {len(copies)} copies with their periodic images")
            volumes = _build_geometry(config, copies)
            centre_points = _centre_points(config, h_bulk, growth)
            gmsh.model.occ.synchronize()
            groups = _classify_surfaces(config, copies)
            groups["centre_points"] = centre_points
            _set_periodic(config, groups["faces"])
            if any(not pieces for pieces in groups["spheres"].values()):
                raise MeshingError("a sphere lost its surface in the boolean cut")
            size_info = _size_field(config, groups, h_sphere, h_bulk, growth)
            _generate(config, groups, h_sphere, algorithm, progress)
        except MeshingError:
            raise
        except Exception as err:
            raise _RetryableMeshingError(f"gmsh failed ({err}; last gmsh error: "
                                         f"{gmsh.logger.getLastError() or 'none'})") from None
        size_info["surface_algorithm"] = SURFACE_ALGORITHMS.get(algorithm, str(algorithm))
        _physical_groups(volumes, groups)
        progress("checks: volumes, areas, periodic faces, quality")
        diag = _diagnostics(config, volumes, groups)
        record = config.to_record()
        record.update(
            sphere_tags=[tags.sphere_tag(i) for i in range(config.ns)],
            phi_mesh=1.0 - diag["V_fluid_mesh"] / config.V_box,
            V_fluid_mesh=diag["V_fluid_mesh"],
            V_fluid_rel_error=diag["V_fluid_mesh"] / config.V_fluid_exact - 1.0,
            h_sphere=h_sphere, h_bulk=h_bulk, size_field=size_info,
            **{k: v for k, v in diag.items() if k != "V_fluid_mesh"},
            physical_groups={"fluid": tags.FLUID, **{str(k): k for k in sorted(groups["faces"])}},
            gmsh_version=gmsh.option.getString("General.Version"),
            msh_format=4.1,
        )
        gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
        gmsh.write(msh_path)
        return record
    finally:
        gmsh.logger.stop()
        gmsh.finalize()


_PROGRESS, _ERROR, _RETRY = "progress: ", "error: ", "retry: "
_CHILD_COMMAND = [sys.executable, "-m", "meshes.mesher"]


def _attempt_in_child(job: dict, verbose: bool, progress) -> dict:
    """Run :func:`_mesh_attempt` in a fresh interpreter (``python -m meshes.mesher``), so that a
    gmsh abort becomes a :class:`MeshingError`. Messages come back on the child's output."""
    child = subprocess.Popen(_CHILD_COMMAND, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             cwd=str(Path(__file__).resolve().parent.parent),
                             env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")})
    child.stdin.write(pickle.dumps(job))
    child.stdin.close()
    tail, message, retry = deque(maxlen=20), None, True
    for raw in child.stdout:
        line = raw.decode(errors="replace").rstrip()
        if line.startswith(_PROGRESS):
            progress(line[len(_PROGRESS):])
        elif line.startswith((_ERROR, _RETRY)):
            message, retry = line.split(": ", 1)[1], line.startswith(_RETRY)
        else:
            tail.append(line)
            if verbose:
                print(line, flush=True)
    code = child.wait()
    if code == 0:
        return json.loads(Path(job["record_path"]).read_text())
    if message is None:
        errors = [t for t in tail if t.startswith("Error")] or list(tail)[-3:]
        what = "gmsh aborted the meshing process" if code < 0 else "the meshing process failed"
        message = f"{what} (exit status {code}): {' | '.join(errors) or 'no message'}"
    raise (_RetryableMeshingError if retry else MeshingError)(message)


def _child_main() -> int:
    """Entry of the child process: one attempt described by a pickled job on stdin."""
    job = pickle.loads(sys.stdin.buffer.read())
    say = lambda prefix, text: print(prefix + text, flush=True)  # noqa: E731
    try:
        # gmsh logs to the pipe, whose tail names the cause if gmsh aborts
        record = _mesh_attempt(job["config"], job["h_sphere"], job["h_bulk"], job["growth"], job["algorithm"],
                               job["msh_path"], True, lambda m: say(_PROGRESS, m))
    except _RetryableMeshingError as err:
        say(_RETRY, str(err))
        return 3
    except MeshingError as err:
        say(_ERROR, str(err))
        return 2
    atomic_write_json(job["record_path"], record)
    return 0


def build_mesh(config: SphereConfiguration, h_sphere: float, h_bulk: float, out_dir, name: str | None = None, *,
               growth: float = DEFAULT_GROWTH, verbose: bool = False, progress=None,
               isolate: bool = True) -> MeshRecord:
    """Mesh the fluid around ``config`` and write ``<out_dir>/<name>.msh`` and ``<name>.json``.

    Parameters
    ----------
    config : the spheres and their box (validated again here).
    h_sphere : element size on the sphere surfaces (units of a).
    h_bulk : element size far from the spheres (units of a).
    out_dir : output folder (created).
    name : file stem; defaults to the configuration kind.
    growth : size increase per unit distance from a sphere surface.
    verbose : let gmsh print its own log.
    progress : optional callable taking a one-line message at each stage (geometry, surface
        mesh, volume mesh, checks), for long runs.
    isolate : run each gmsh attempt in a child process (default), so that a gmsh abort is
        reported as a MeshingError instead of killing the caller; False meshes in this process.

    Returns
    -------
    MeshRecord with the two paths and the JSON record (see README of ``meshes``: centres, images,
    sphere tags, box, phi nominal and measured, volumes, gaps, sizes, counts, quality, provenance).

    Raises
    ------
    MeshingError
        for unusable sizes or when gmsh fails; nothing is left in ``out_dir`` then.
    """
    validate(config)
    _check_sizes(config, h_sphere, h_bulk, growth)
    name = name or config.kind
    out_dir = Path(out_dir)
    progress = progress or (lambda message: None)
    start = time.perf_counter()
    failures = []
    with tempfile.TemporaryDirectory(prefix="sphere-mesh-") as scratch:
        for algorithm, label in SURFACE_ALGORITHMS.items():
            job = {"config": config, "h_sphere": h_sphere, "h_bulk": h_bulk, "growth": growth, "algorithm": algorithm,
                   "msh_path": os.path.join(scratch, f"{name}.{algorithm}.msh"),
                   "record_path": os.path.join(scratch, f"{name}.{algorithm}.json")}
            try:
                if isolate:
                    record = _attempt_in_child(job, verbose, progress)
                else:
                    record = _mesh_attempt(config, h_sphere, h_bulk, growth, algorithm, job["msh_path"], verbose,
                                           progress)
                break
            except _RetryableMeshingError as err:
                failures.append(f"{label}: {err}")
                progress(f"{label} failed ({err}); trying the next surface algorithm")
        else:
            raise MeshingError(f"gmsh could not mesh the {config.kind} geometry with any surface algorithm ("
                               + "; ".join(failures) + "): try a slightly different h_sphere or h_bulk")
        wall = time.perf_counter() - start
        record.update(wall_time_s=wall, failed_attempts=failures)
        record["provenance"] = provenance(stage="meshes", msh=f"{name}.msh", wall_time_s=wall)
        msh_path, json_path = out_dir / f"{name}.msh", out_dir / f"{name}.json"
        out_dir.mkdir(parents=True, exist_ok=True)
        # copy next to the target, then rename: a reader never sees half a mesh
        fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=f".{name}.", suffix=".msh")
        os.close(fd)
        try:
            shutil.copyfile(job["msh_path"], tmp)
            os.chmod(tmp, 0o644)
            atomic_write_json(json_path, record)
            os.replace(tmp, msh_path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            json_path.unlink(missing_ok=True)
            raise
    return MeshRecord(msh_path, json_path, record)


if __name__ == "__main__":
    sys.exit(_child_main())
