"""Watertight manifolds: repair, union, and how far a repair moved a surface.

Every mesh used for signed distances must be a closed, consistently wound 2-manifold. The repair
ladder is, in order (the first that yields a manifold of positive volume wins):

1. ``as-is``: the mesh already is a manifold;
2. ``merge``: vertices welded by position and manifold3d's ``merge`` closing near-coincident open
   edges (removes degenerate slivers, closes cracks);
3. ``remesh``: a volumetric remesh: distances signed by generalised winding numbers on a grid,
   marching cubes at the zero level set (closes real holes; moves the surface by about a grid cell);
4. ``hull``: the convex hull (only where the caller allows it, e.g. for small robot link parts).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import manifold3d as m3d
import numpy as np
import trimesh

log = logging.getLogger(__name__)


def to_manifold(vertices: np.ndarray, faces: np.ndarray, merge: bool = True) -> m3d.Manifold | None:
    """A manifold3d solid from a triangle mesh, or None where it is not a valid manifold."""
    if len(faces) == 0:
        return None
    mesh = m3d.Mesh(
        vert_properties=np.ascontiguousarray(vertices, np.float32),
        tri_verts=np.ascontiguousarray(faces, np.uint32),
    )
    if merge:
        mesh.merge()
    solid = m3d.Manifold(mesh)
    if solid.status() != m3d.Error.NoError or solid.is_empty() or solid.volume() <= 0:
        return None
    return solid


def from_manifold(solid: m3d.Manifold) -> trimesh.Trimesh:
    """A trimesh (float64, not re-processed) from a manifold3d solid."""
    mesh = solid.to_mesh()
    return trimesh.Trimesh(
        np.asarray(mesh.vert_properties[:, :3], np.float64), np.asarray(mesh.tri_verts, np.int64), process=False
    )


def weld(mesh: trimesh.Trimesh, digits: int = 7) -> trimesh.Trimesh:
    """Merge vertices by position only (ignoring UV and normal seams), drop degenerate faces."""
    out = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    out.merge_vertices(digits_vertex=digits, merge_tex=True, merge_norm=True)
    out.update_faces(out.nondegenerate_faces())
    out.update_faces(out.unique_faces())
    out.remove_unreferenced_vertices()
    return out


def is_watertight_manifold(mesh: trimesh.Trimesh) -> bool:
    """Closed, consistently wound, and positive volume."""
    with np.errstate(invalid="ignore", divide="ignore"):  # trimesh's centre of mass of a zero volume
        return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def winding_remesh(mesh: trimesh.Trimesh, cells: int = 160) -> trimesh.Trimesh | None:
    """Volumetric repair: winding-number-signed distance on a grid, surface at its zero level set."""
    from skimage.measure import marching_cubes

    from ngdata.sdf import winding_signed_distance

    if len(mesh.faces) == 0:  # every face was degenerate
        return None
    lo, hi = mesh.bounds
    pitch = float((hi - lo).max()) / cells
    # an irrational fraction of a cell off the bounds, so that no axis-aligned face of the input
    # lies on a plane of grid nodes (zeros on nodes make marching cubes' surface non-manifold)
    lo = lo - (3 + 0.5 ** 0.5 - 0.5) * pitch
    shape = np.ceil((hi + 3 * pitch - lo) / pitch).astype(int) + 1
    axes = [lo[i] + pitch * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    d = winding_signed_distance(mesh.vertices, mesh.faces, grid).reshape(shape)
    if d.min() >= 0:
        return None
    verts, faces, _, _ = marching_cubes(d, level=0.0, spacing=(pitch,) * 3)
    out = trimesh.Trimesh(verts + lo, faces, process=True)
    if out.volume < 0:
        out.invert()
    solid = to_manifold(out.vertices, out.faces)
    return None if solid is None else from_manifold(solid)


@dataclass(frozen=True)
class Repair:
    """The outcome of :func:`make_watertight`."""

    mesh: trimesh.Trimesh
    method: str  # as-is | merge | remesh | hull

    @property
    def repaired(self) -> bool:
        return self.method != "as-is"


def make_watertight(mesh: trimesh.Trimesh, allow_remesh: bool = True, allow_hull: bool = False) -> Repair:
    """Return a watertight manifold version of ``mesh`` and the method that produced it.

    Raises ``ValueError`` if no allowed method yields a solid.
    """
    if is_watertight_manifold(mesh) and to_manifold(mesh.vertices, mesh.faces, merge=False) is not None:
        return Repair(trimesh.Trimesh(mesh.vertices, mesh.faces, process=False), "as-is")
    solid = to_manifold(mesh.vertices, mesh.faces, merge=True)
    welded = weld(mesh)
    if solid is None:
        solid = to_manifold(welded.vertices, welded.faces, merge=True)
    if solid is not None:
        return Repair(from_manifold(solid), "merge")
    if allow_remesh:
        out = winding_remesh(welded)
        if out is not None:
            return Repair(out, "remesh")
    if allow_hull:
        hull = welded.convex_hull
        if hull.volume > 0:
            return Repair(trimesh.Trimesh(hull.vertices, hull.faces, process=False), "hull")
    raise ValueError("mesh cannot be made a watertight manifold (no repair method succeeded)")


def union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union of watertight meshes (manifold3d), itself watertight."""
    solids = []
    for m in meshes:
        s = to_manifold(m.vertices, m.faces, merge=False)
        if s is None:
            s = to_manifold(m.vertices, m.faces, merge=True)
        if s is None:
            raise ValueError("union: an input mesh is not a watertight manifold")
        solids.append(s)
    if not solids:
        raise ValueError("union of no meshes")
    return from_manifold(m3d.Manifold.batch_boolean(solids, m3d.OpType.Add))


def surface_deviation(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 20000, seed: int = 0) -> dict[str, float]:
    """Symmetric surface distance between two meshes, metres.

    ``n`` points are sampled on each surface (seeded) and their unsigned distance to the other
    surface is measured exactly. Returns ``mean_m`` (mean over both directions) and ``max_m``
    (the larger one-sided maximum, a sampled Hausdorff distance).
    """
    from ngdata.sdf import SignedDistance

    pa, _ = trimesh.sample.sample_surface(a, n, seed=seed)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=seed + 1)
    dab = np.abs(SignedDistance(b.vertices, b.faces).query(pa)[0])
    dba = np.abs(SignedDistance(a.vertices, a.faces).query(pb)[0])
    return {
        "mean_m": float(0.5 * (dab.mean() + dba.mean())),
        "max_m": float(max(dab.max(), dba.max())),
    }


def convex_pieces(mesh: trimesh.Trimesh, cells=(3, 3, 3)) -> list[trimesh.Trimesh]:
    """Convex hulls of the solid cut into a grid of ``cells`` slabs per axis (a cheap convex
    decomposition for physics engines: each hull bulges past a concave surface by at most what
    one cell's piece does, instead of the whole object's hull)."""
    solid = to_manifold(mesh.vertices, mesh.faces)
    if solid is None:
        raise ValueError("convex_pieces needs a watertight manifold")
    lo, hi = mesh.bounds
    pieces = [solid]
    for axis in range(3):
        cuts = np.linspace(lo[axis], hi[axis], cells[axis] + 1)[1:-1]
        normal = [0.0, 0.0, 0.0]
        normal[axis] = 1.0
        nxt = []
        for p in pieces:
            rest = p
            for c in cuts:
                above, below = rest.split_by_plane(normal, float(c))
                if not below.is_empty():
                    nxt.append(below)
                rest = above
            if not rest.is_empty():
                nxt.append(rest)
        pieces = nxt
    out = []
    for p in pieces:
        for part in p.decompose():
            if part.volume() > 1e-12:
                out.append(from_manifold(part.hull()))
    return out


def hull_depths(hull: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(N,) how deep each of ``points`` (N, 3) lies inside the convex ``hull`` (the smallest distance
    to the planes of its faces; negative outside), in the points' units."""
    n = hull.face_normals
    d = np.einsum("fk,fk->f", hull.triangles[:, 0], n)
    return (d[None] - np.asarray(points, float) @ n.T).min(1)


def _parts(solid: m3d.Manifold) -> list[m3d.Manifold]:
    return [p for p in solid.decompose() if p.volume() > 1e-12]


def fitted_pieces(mesh: trimesh.Trimesh, tol_m: float = 1e-3, quantile: float = 0.99, max_pieces: int = 8,
                  samples: int = 3000, seed: int = 0) -> list[trimesh.Trimesh]:
    """Convex hulls of pieces of the solid, split where their hulls bulge past its surface.

    A body colliding as a compound of convex hulls feels the union of the hulls, which covers the
    solid and bulges past its concave parts. Starting from the whole solid's hull, the piece whose
    hull bulges most (summed over ``samples`` seeded points of the mesh's surface, the depth of each
    inside the union beyond ``tol_m``) is cut by whichever of nine planes (a quarter, half and three
    quarters along each axis of its bounding box, leaving at most ``max_pieces`` and no part under 1 %
    of the piece's volume) leaves the least bulge, until the ``quantile`` of the surface points'
    depths is at most ``tol_m`` or no piece that bulges can be cut. A box with a dent gets a few
    pieces around the dent instead of a grid's 27 everywhere (docs/results.md, "Objects fitted with
    fewer collision pieces").
    """
    solid = to_manifold(mesh.vertices, mesh.faces)
    if solid is None:
        raise ValueError("fitted_pieces needs a watertight manifold")
    p, _ = trimesh.sample.sample_surface(mesh, samples, seed=seed)
    parts = [(s, from_manifold(s.hull())) for s in _parts(solid)]
    depth = np.stack([hull_depths(h, p) for _, h in parts])  # (pieces, samples)
    stuck = np.zeros(len(parts), bool)  # pieces no allowed cut splits
    while len(parts) < max_pieces:
        union = depth.max(0)
        if np.quantile(union, quantile) <= tol_m:
            break
        excess = np.bincount(depth.argmax(0), np.maximum(union - tol_m, 0.0), minlength=len(parts))
        excess[stuck] = 0.0
        if not excess.max() > 0:
            break
        k = int(excess.argmax())
        rest = np.delete(depth, k, 0).max(0) if len(parts) > 1 else np.full(len(p), -np.inf)
        solid_k = parts[k][0]
        box = np.asarray(solid_k.bounding_box(), float)  # (min x, y, z, max x, y, z)
        best = None
        for axis in range(3):
            normal = [0.0, 0.0, 0.0]
            normal[axis] = 1.0
            for f in (0.5, 0.25, 0.75):
                halves = solid_k.split_by_plane(normal, float(box[axis] + f * (box[axis + 3] - box[axis])))
                new = [q for half in halves if not half.is_empty() for q in _parts(half)]
                if (len(new) < 2 or len(parts) - 1 + len(new) > max_pieces
                        or min(q.volume() for q in new) < 0.01 * solid_k.volume()):  # no slivers
                    continue
                hulls = [from_manifold(q.hull()) for q in new]
                d_new = np.stack([hull_depths(h, p) for h in hulls])
                cost = float(np.maximum(np.maximum(d_new.max(0), rest) - tol_m, 0.0).sum())
                if best is None or cost < best[0]:
                    best = (cost, list(zip(new, hulls, strict=True)), d_new)
        if best is None:
            stuck[k] = True
            continue
        parts = parts[:k] + parts[k + 1:] + best[1]
        depth = np.concatenate([np.delete(depth, k, 0), best[2]])
        stuck = np.concatenate([np.delete(stuck, k), np.zeros(len(best[1]), bool)])
    return [h for _, h in parts]


def _sphere_directions(k: int) -> np.ndarray:
    """(k, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    i = np.arange(k) + 0.5
    polar = np.arccos(1.0 - 2.0 * i / k)
    azimuth = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)


def simplify_hull(hull: trimesh.Trimesh, tol_m: float, start_directions: int = 16) -> trimesh.Trimesh:
    """A convex hull with fewer vertices, inside ``hull`` and within ``tol_m`` of every vertex of it.

    Keeps the extreme vertices of ``hull`` along a growing set of directions (16, 32, ...) until the
    hull of the kept vertices comes within ``tol_m`` (metres, exact point-to-surface distance) of
    every dropped vertex; returns ``hull`` itself when that would keep nearly all of them. A physics
    engine's convex collision cost grows with the vertex count (support-point search), so the
    sub-millimetre pieces of a tessellated curved surface cost time without changing the contact.
    """
    v = np.asarray(hull.vertices, float)
    k = start_directions
    while True:
        keep = np.unique(np.argmax(v @ _sphere_directions(k).T, axis=0))
        if len(keep) >= 0.75 * len(v) or len(keep) < 4:
            return hull
        reduced = trimesh.convex.convex_hull(v[keep])
        _, dist, _ = trimesh.proximity.closest_point(reduced, v)
        if float(dist.max()) <= tol_m:
            return reduced
        k *= 2


# -- shells: overlaps, cavities, self-intersections -----------------------------------------------
@dataclass(frozen=True)
class Shells:
    """The outcome of :func:`resolve_overlaps`.

    mesh : the solid: the input, or the boolean union of its outward shells where they overlapped
    bodies : separate bodies (outward shells) in ``mesh``
    cavities : inward shells (voids inside a body) in ``mesh``
    overlap_m3 : volume counted twice by the input's overlapping shells (0 where none overlapped);
        the union removed it
    input_bodies : outward shells of the input
    """

    mesh: trimesh.Trimesh
    bodies: int
    cavities: int
    overlap_m3: float
    input_bodies: int = 1

    @property
    def united(self) -> bool:
        return self.overlap_m3 > 0


def resolve_overlaps(mesh: trimesh.Trimesh, rel_tol: float = 1e-5) -> Shells:
    """Find overlapping shells of a watertight manifold and replace them by their union.

    A mesh may hold several closed shells. Outward shells (positive volume) are bodies, inward ones
    (negative volume) cavities. Where bodies overlap (the union's volume is below the sum of theirs
    by more than ``rel_tol`` of that sum; a body inside another counts), the solid is the boolean
    union of the bodies (manifold3d: exact, no surface moves; what lay inside another body goes).
    Cavities are kept when the bodies do not overlap; bodies that overlap around a cavity raise
    ``ValueError`` (a union would need to know which body the cavity belongs to), and so does an
    inward shell that lies outside every body (a body wound inside out).
    """
    solid = to_manifold(mesh.vertices, mesh.faces, merge=False)
    if solid is None:
        raise ValueError("resolve_overlaps needs a watertight manifold")
    parts = [p for p in solid.decompose() if abs(p.volume()) > 0]
    bodies = [p for p in parts if p.volume() > 0]
    cavities = [p for p in parts if p.volume() < 0]
    if len(parts) == 1:
        return Shells(mesh, 1 if parts[0].volume() > 0 else 0, 0 if parts[0].volume() > 0 else 1, 0.0)
    total = float(sum(p.volume() for p in bodies))
    union_solid = m3d.Manifold.batch_boolean(bodies, m3d.OpType.Add) if len(bodies) > 1 else bodies[0]
    overlap = total - float(union_solid.volume())
    if cavities:
        # an inward shell must enclose a void inside some body: its inside-out copy minus the bodies
        # leaves (almost) nothing
        for c in cavities:
            mc = c.to_mesh()
            flipped = to_manifold(np.array(mc.vert_properties[:, :3], np.float64), np.array(mc.tri_verts[:, ::-1], np.int64),
                                  merge=False)
            if flipped is None:
                raise ValueError("an inward (negatively wound) shell is not a closed manifold")
            outside = float((flipped - union_solid).volume())
            if outside > rel_tol * max(float(flipped.volume()), 1e-30):
                raise ValueError(f"a shell is wound inside out (negative volume {c.volume():.3g} m^3) and lies "
                                 "outside every other shell; flip its faces")
    if overlap <= rel_tol * total:
        return Shells(mesh, len(bodies), len(cavities), 0.0, len(bodies))
    if cavities:
        raise ValueError(f"{len(bodies)} shells overlap (by {overlap:.3g} m^3) and the mesh also has {len(cavities)} "
                         "inward shell(s) (cavities); a union cannot tell which body a cavity belongs to")
    united = from_manifold(union_solid)
    log.debug("%d overlapping shells united: %.3g m^3 had been counted twice", len(bodies), overlap)
    return Shells(united, len(union_solid.decompose()), 0, overlap, len(bodies))


def sign_disagreement(mesh: trimesh.Trimesh, n: int = 8192, seed: int = 0, near_share: float = 0.5) -> tuple[int, int]:
    """How many of ``n`` test points the surface normals and the winding number put on different sides.

    The signed distance's sign comes from the closest feature's (pseudo-)normal, which is right
    only where the surface bounds one solid once: where shells overlap or a surface passes through
    itself, points inside get a positive distance. The generalised winding number counts how often
    the surface wraps a point and is not fooled. Test points: ``1 - near_share`` of ``n`` uniform
    in the bounding box grown by 5 %, the rest stepped 1 % of the largest extent along the normal,
    inwards and outwards, from seeded surface samples. Points within 1e-5 of the extent of the
    surface are skipped (either sign is right there). Returns (disagreeing points, points tested).
    """
    from ngdata.sdf import SignedDistance

    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    size = float((hi - lo).max())
    n_near = int(n * near_share) // 2
    uniform = rng.uniform(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo), (n - 2 * n_near, 3))
    p, face = trimesh.sample.sample_surface(mesh, n_near, seed=seed)
    nrm = mesh.face_normals[face]
    points = np.concatenate([uniform, p + 0.01 * size * nrm, p - 0.01 * size * nrm])
    by_normal = SignedDistance(mesh.vertices, mesh.faces)(points)
    by_winding = SignedDistance(mesh.vertices, mesh.faces, sign="winding")(points)
    tested = np.abs(by_normal) > 1e-5 * size
    bad = tested & ((by_normal < 0) != (by_winding < 0))
    return int(bad.sum()), int(tested.sum())
