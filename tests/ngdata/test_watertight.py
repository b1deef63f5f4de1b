import numpy as np
import pytest
import trimesh

from ngdata.watertight import (
    fitted_pieces,
    hull_depths,
    make_watertight,
    resolve_overlaps,
    sign_disagreement,
    surface_deviation,
    union,
)


def test_watertight_input_is_kept():
    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    rep = make_watertight(box)
    assert rep.method == "as-is" and not rep.repaired


def test_triangle_soup_is_welded():
    box = trimesh.creation.box(extents=[0.1, 0.2, 0.3])
    soup = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3), process=False)
    assert not soup.is_watertight
    rep = make_watertight(soup)
    assert rep.method == "merge" and rep.mesh.is_watertight
    assert abs(rep.mesh.volume - 0.006) < 1e-9


def test_hole_is_closed_by_remesh_with_small_deviation():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[5:], process=False)
    rep = make_watertight(holed)
    assert rep.method == "remesh" and rep.mesh.is_watertight and rep.mesh.volume > 0
    dev = surface_deviation(holed, rep.mesh, n=5000)
    assert dev["mean_m"] < 1e-3 and dev["max_m"] < 5e-3


def test_unrepairable_without_hull_raises():
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    with pytest.raises(ValueError):
        make_watertight(flat, allow_remesh=False, allow_hull=False)


def test_union_of_overlapping_boxes():
    a = trimesh.creation.box(extents=[0.2, 0.1, 0.1])
    b = trimesh.creation.box(extents=[0.1, 0.2, 0.1])
    u = union([a, b])
    assert u.is_watertight
    assert abs(u.volume - (0.002 + 0.002 - 0.001)) < 1e-9


def test_deviation_of_a_known_offset():
    a = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    b = trimesh.creation.box(extents=[0.12, 0.12, 0.12])
    dev = surface_deviation(a, b, n=4000)
    # inner-box points are all exactly 1 cm from the outer box; outer-box points 1 cm to sqrt(3) cm
    assert 0.01 - 1e-6 <= dev["max_m"] <= np.sqrt(3) * 0.01 + 1e-6
    assert 0.01 - 1e-6 <= dev["mean_m"] < 0.012


def test_simplified_hull_keeps_a_box_and_thins_a_sphere_within_tolerance():
    from ngdata.watertight import simplify_hull

    box = trimesh.creation.box((0.04, 0.02, 0.01))
    assert len(simplify_hull(box, 1e-3).vertices) == 8  # nothing to drop: every vertex is a corner
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.03)  # 2562 vertices
    thin = simplify_hull(sphere, 1e-3)
    assert len(thin.vertices) < len(sphere.vertices) / 5
    _, dist, _ = trimesh.proximity.closest_point(thin, sphere.vertices)
    assert dist.max() <= 1e-3  # every dropped vertex within the tolerance of the thinned hull
    assert thin.volume <= sphere.volume and thin.is_convex  # from inside: never larger than the piece
    finer = simplify_hull(sphere, 2e-4)
    assert len(thin.vertices) < len(finer.vertices)  # a tighter tolerance keeps more vertices


def _ell() -> trimesh.Trimesh:
    """An L of two 12 x 4 x 4 cm bars: its hull fills the inner corner, 8 cm deep."""
    return union([trimesh.creation.box([0.12, 0.04, 0.04], transform=trimesh.transformations.translation_matrix([0.04, 0, 0])),
                  trimesh.creation.box([0.04, 0.12, 0.04], transform=trimesh.transformations.translation_matrix([0, 0.04, 0]))])


def _bulge(pieces, mesh, n=2000):
    """(n,) how far inside the union of ``pieces`` points on ``mesh``'s surface lie (m)."""
    p, _ = trimesh.sample.sample_surface(mesh, n, seed=5)
    return np.stack([hull_depths(h, p) for h in pieces]).max(0)


def test_hull_depths_of_a_box():
    box = trimesh.creation.box([0.02, 0.04, 0.06])
    d = hull_depths(box, np.array([[0.0, 0.0, 0.0], [0.009, 0.0, 0.0], [0.0, 0.0, 0.04]]))
    np.testing.assert_allclose(d, [0.01, 0.001, -0.01], atol=1e-12)


def test_fitted_pieces_follow_a_concave_corner_within_the_tolerance():
    ell = _ell()
    assert np.quantile(_bulge([ell.convex_hull], ell), 0.99) > 0.01  # the hull bulges by centimetres
    pieces = fitted_pieces(ell, tol_m=1e-3)
    assert 2 <= len(pieces) <= 6  # cuts near the corner, not a grid's 27
    assert np.quantile(_bulge(pieces, ell), 0.99) <= 1e-3
    # the pieces still cover the solid: its points lie inside some hull
    inside = trimesh.sample.volume_mesh(ell, 500)
    assert (np.stack([hull_depths(h, inside) for h in pieces]).max(0) >= -1e-9).all()
    again = fitted_pieces(ell, tol_m=1e-3)  # seeded: the same pieces
    assert [len(p.vertices) for p in again] == [len(p.vertices) for p in pieces]
    np.testing.assert_array_equal(np.concatenate([p.vertices for p in again]), np.concatenate([p.vertices for p in pieces]))


def test_fitted_pieces_of_a_convex_solid_and_the_piece_cap():
    box = trimesh.creation.box([0.05, 0.03, 0.02])
    (piece,) = fitted_pieces(box, tol_m=1e-3)
    assert piece.volume == pytest.approx(box.volume, rel=1e-9)
    assert len(fitted_pieces(_ell(), tol_m=1e-6, max_pieces=3)) == 3


# -- shells: overlaps, cavities, self-intersections (issue 42) -----------------------------------
def _box(extents, at=(0.0, 0.0, 0.0), inward=False) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(at))
    if inward:
        b.invert()
    return b


def _joined(*parts) -> trimesh.Trimesh:
    """One mesh holding all the parts' shells, as a file with several bodies would."""
    return trimesh.util.concatenate(list(parts))


def test_overlapping_boxes_are_united_and_their_signs_become_right():
    mesh = _joined(_box([0.1] * 3), _box([0.1] * 3, at=(0.05, 0.03, 0.02)))
    bad, tested = sign_disagreement(mesh)
    assert bad > 0.05 * tested  # the normals put a good share of the inside outside
    shells = resolve_overlaps(mesh)
    assert shells.united and shells.input_bodies == 2 and shells.bodies == 1 and shells.cavities == 0
    assert shells.overlap_m3 == pytest.approx(0.05 * 0.07 * 0.08, rel=1e-5)
    assert shells.mesh.volume == pytest.approx(0.002 - 0.05 * 0.07 * 0.08, rel=1e-5)
    assert shells.mesh.is_watertight and sign_disagreement(shells.mesh)[0] == 0


def test_a_box_inside_a_box_is_united_a_cavity_is_kept_and_separate_boxes_stay_separate():
    nested = resolve_overlaps(_joined(_box([0.1] * 3), _box([0.05] * 3)))
    assert nested.united and nested.bodies == 1 and nested.mesh.volume == pytest.approx(0.001, rel=1e-6)
    hollow = resolve_overlaps(_joined(_box([0.1] * 3), _box([0.05] * 3, inward=True)))
    assert not hollow.united and hollow.bodies == 1 and hollow.cavities == 1
    assert hollow.mesh.volume == pytest.approx(0.001 - 0.05 ** 3, rel=1e-6)
    apart = resolve_overlaps(_joined(_box([0.1] * 3), _box([0.1] * 3, at=(0.3, 0, 0))))
    assert not apart.united and apart.bodies == 2 and apart.mesh.volume == pytest.approx(0.002, rel=1e-6)
    single = resolve_overlaps(_box([0.1] * 3))
    assert (single.bodies, single.cavities, single.overlap_m3) == (1, 0, 0.0)


def test_shells_that_a_union_cannot_resolve_are_refused():
    with pytest.raises(ValueError, match="cannot tell which body a cavity belongs to"):
        resolve_overlaps(_joined(_box([0.1] * 3), _box([0.1] * 3, at=(0.05, 0, 0)), _box([0.02] * 3, inward=True)))
    with pytest.raises(ValueError, match="inside out"):
        resolve_overlaps(_joined(_box([0.1] * 3), _box([0.05] * 3, at=(0.3, 0, 0), inward=True)))


def test_all_degenerate_faces_raise_a_value_error_not_a_type_error():
    line = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.15, 0, 0]],
                           [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]], process=False)
    with pytest.raises(ValueError, match="cannot be made a watertight manifold"):
        make_watertight(line)
