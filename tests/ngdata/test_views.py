import subprocess
import sys

import numpy as np
import pytest
import trimesh

from ngdata.errors import NgDataError
from ngdata.sdf import SignedDistance
from ngdata.views import fibonacci_directions, render_views, voxel_downsample


def _box_and_ball():
    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.015)
    ball.apply_translation([0.06, 0, 0])
    return box, ball


def _eyes(extrinsics):
    """Camera centres (V, 3) of world -> camera matrices."""
    R, t = extrinsics[:, :3, :3], extrinsics[:, :3, 3]
    return -np.einsum("vji,vj->vi", R, t)


def test_fibonacci_directions_cover_the_sphere():
    d = fibonacci_directions(128)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.abs(d.mean(axis=0)).max() < 0.02  # balanced
    assert (d[:, 2] > 0.9).any() and (d[:, 2] < -0.9).any()


def test_voxel_downsample_keeps_one_point_per_cell():
    p = np.array([[0.0001, 0, 0], [0.0002, 0, 0], [0.003, 0, 0]])
    assert list(voxel_downsample(p, 0.002)) == [0, 2]


def test_voxel_downsample_keeps_the_first_point_of_each_voxel():
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.1, 0.1, (20000, 3))
    keep = voxel_downsample(p, 0.01)
    keys = np.floor(p / 0.01).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)  # the definition, the slow way
    np.testing.assert_array_equal(keep, np.sort(first))
    far = p.copy()
    far[0] = [1e6, -1e6, 1e6]  # too many voxels for one integer key: the fallback path
    keys = np.floor(far / 0.01).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    np.testing.assert_array_equal(voxel_downsample(far, 0.01), np.sort(first))


# ------------------------------------------------------------------------------------- raycast core
def test_look_at_is_pybullets_view_matrix():
    pb = pytest.importorskip("pybullet")
    from ngdata.raycast import look_at

    for eye, target, up in (([0.3, 0.2, 0.1], [0, 0, 0], [0, 0, 1]), ([0.01, -0.02, -0.5], [0.0, 0.01, 0], [0, 1, 0])):
        V = look_at(eye, target, up)
        ref = np.asarray(pb.computeViewMatrix(eye, target, up)).reshape(4, 4).T
        np.testing.assert_allclose(V, ref, atol=1e-6)  # PyBullet's is float32
        np.testing.assert_allclose(V[:3, :3] @ V[:3, :3].T, np.eye(3), atol=1e-12)
        assert (V[:3, :3] @ (np.asarray(target) - eye))[2] < 0  # the target is in front: z < 0


def test_camera_rays_pass_through_the_pixel_centres():
    from ngdata.raycast import camera_rays, intrinsics, look_at

    size, fov = 16, 50.0
    V = look_at([0.2, -0.1, 0.3], [0, 0, 0], [0, 0, 1])
    o, d = camera_rays(V, size, fov, near=0.05)
    assert o.shape == d.shape == (1, size * size, 3)
    np.testing.assert_allclose(np.linalg.norm(d[0], axis=1), 1.0)
    start = o[0] @ V[:3, :3].T + V[:3, 3]
    np.testing.assert_allclose(start[:, 2], -0.05, atol=1e-12)  # the rays start on the near plane
    cam = (o[0] + 0.3 * d[0]) @ V[:3, :3].T + V[:3, 3]  # a point further along each ray, through the pinhole
    fx, fy, cx, cy = intrinsics(size, fov)
    col = fx * cam[:, 0] / -cam[:, 2] + cx
    row = cy - fy * cam[:, 1] / -cam[:, 2]  # image rows run downwards
    rows, cols = np.divmod(np.arange(size * size), size)
    np.testing.assert_allclose(col, cols + 0.5, atol=1e-9)
    np.testing.assert_allclose(row, rows + 0.5, atol=1e-9)


def test_raycaster_hits_misses_labels_and_normals():
    from ngdata.raycast import RayCaster

    box, ball = _box_and_ball()
    rc = RayCaster([box, ball])
    o = np.array([[-1.0, 0.001, 0.002], [0.06, 0.0, 1.0], [0.0, 1.0, 0.5], [-1.0, 0.0, 0.0]])
    d = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 0, 1.0], [1.0, 0, 0]])
    h = rc.cast(o, d)
    np.testing.assert_allclose(h.t[:2], [1.0 - 0.03, 1.0 - 0.015], atol=1e-6)  # box face at x = -0.03, ball top
    assert np.isinf(h.t[2]) and h.label[2] == -1 and h.face[2] == -1 and np.isnan(h.normal[2]).all()
    assert list(h.label[[0, 1, 3]]) == [0, 1, 0] and list(h.hit) == [True, True, False, True]
    np.testing.assert_allclose(h.normal[0], [-1, 0, 0], atol=1e-12)  # the box's outward face normal
    assert h.normal[1, 2] > 0.95  # near the ball's north pole
    short = rc.cast(o[:1], d[:1], max_t=0.5)
    assert short.label[0] == -1  # the face is 0.97 away
    assert rc.face_label.shape == (len(box.faces) + len(ball.faces),)


def test_pinhole_kernel_casts_the_numpy_camera_rays():
    from ngdata.raycast import RayCaster, camera_rays, look_at

    box, ball = _box_and_ball()
    rc = RayCaster([box, ball])
    E = np.stack([look_at([0.3, 0.1, 0.2], [0, 0, 0], [0, 0, 1]), look_at([-0.2, 0.25, -0.1], [0.02, 0, 0], [0, 0, 1])])
    near, far = 0.1, 1.0
    t, face = rc.cast_pinhole(E, 48, 45.0, near, far)
    o, d = camera_rays(E, 48, 45.0, near)
    t_ref, face_ref = rc.cast_faces(o.reshape(-1, 3), d.reshape(-1, 3))
    t_ref = t_ref + np.linalg.norm(o.reshape(-1, 3) - np.repeat(_eyes(E), 48 * 48, axis=0), axis=1)
    assert (face >= 0).sum() > 300
    assert np.mean(face == face_ref) > 0.999  # float32 rays: an edge pixel may land on the neighbour face
    both = (face >= 0) & (face_ref >= 0)
    np.testing.assert_allclose(t[both], t_ref[both], atol=1e-5)


# ------------------------------------------------------------------------------------- raster core
def _agreement(meshes, n_views: int, size: int, fov: float = 45.0) -> dict:
    """Per-pixel comparison of the rasterised and the ray-cast cameras of render_views' layout."""
    from ngdata.raycast import RayCaster, camera_hits, look_at_batch
    from ngdata.views import _fibonacci_cameras

    allv = np.concatenate([m.vertices for m in meshes])
    centre = 0.5 * (allv.min(axis=0) + allv.max(axis=0))
    radius = float(np.linalg.norm(allv - centre, axis=1).max())
    distance = radius / np.sin(np.radians(fov) / 2) * 1.1
    near, far = max(distance - 1.5 * radius, 1e-3), distance + 1.5 * radius
    eyes, ups = _fibonacci_cameras(centre, distance, n_views)
    E = look_at_batch(eyes, centre, ups)
    caster = RayCaster(meshes)
    n = n_views * size * size
    out = {}
    for method in ("raycast", "raster"):
        h = camera_hits(caster, E, size, fov, near, far, method=method)
        ray = h.view * size * size + h.pixel
        label, face, points = np.full(n, -1), np.full(n, -1), np.full((n, 3), np.nan)
        label[ray], face[ray], points[ray] = h.label, h.face, h.points
        out[method] = label, face, points
    (lc, fc, pc), (lr, fr, pr) = out["raycast"], out["raster"]
    same = (fc >= 0) & (fc == fr)
    return {"hits": int((lc >= 0).sum()), "hit_agree": np.mean((lc >= 0) == (lr >= 0)), "label_agree": np.mean(lc == lr),
            "face_agree": same.sum() / max(1, ((fc >= 0) | (fr >= 0)).sum()),
            "dp": np.linalg.norm(pc[same] - pr[same], axis=1)}


@pytest.mark.parametrize("scene", ["box_and_ball", "hand_and_ball"])
def test_raster_sees_what_the_ray_caster_sees(scene):
    meshes, n_views, size = (list(_box_and_ball()), 16, 64) if scene == "box_and_ball" else (_hand_and_ball(), 8, 48)
    a = _agreement(meshes, n_views, size)
    assert a["hits"] > 3000
    # before voxel fusion: hit or miss and the label agree on >= 99.5 % of the pixels (all of them
    # here; a float rounding on a silhouette may decide one pixel the other way), the face on
    # >= 99.5 % of the hit pixels, and the points of those to 1e-6 m (the ray caster's float32 hit
    # distances; the rasteriser's points are float64 ray-plane intersections)
    assert a["hit_agree"] >= 0.995 and a["label_agree"] >= 0.995 and a["face_agree"] >= 0.995, a
    assert a["dp"].max() < 1e-6, a["dp"].max()


def test_raster_pinhole_is_cast_pinhole_by_another_road():
    from ngdata.raycast import RayCaster, look_at

    box, ball = _box_and_ball()
    rc = RayCaster([box, ball])
    E = np.stack([look_at([0.3, 0.1, 0.2], [0, 0, 0], [0, 0, 1]), look_at([-0.2, 0.25, -0.1], [0.02, 0, 0], [0, 0, 1])])
    t_ref, face_ref = rc.cast_pinhole(E, 48, 45.0, 0.1, 1.0)
    t, face = rc.raster_pinhole(E, 48, 45.0, 0.1, 1.0)
    assert t.shape == face.shape == (2 * 48 * 48,) and t.dtype == np.float32 and face.dtype == np.int32
    assert (face >= 0).sum() > 300 and np.mean(face == face_ref) > 0.999
    assert np.isinf(t[face < 0]).all()
    both = (face >= 0) & (face == face_ref)
    np.testing.assert_allclose(t[both], t_ref[both], atol=1e-6)
    with pytest.raises(ValueError, match="method="):
        from ngdata.raycast import camera_hits

        camera_hits(rc, E, 16, 45.0, 0.1, 1.0, method="nope")


def test_raster_leaves_no_gap_where_pixel_centres_fall_on_shared_edges_and_vertices():
    from ngdata.raycast import RayCaster, camera_directions, look_at

    # looking down -z from the origin at the plane z = -1, 16 x 16 pixels, 90 degrees: the pixel
    # centres' rays meet the plane at odd multiples of 1/16; the grid's vertices sit on them, so
    # every pixel centre is a vertex shared by six triangles, and the diagonals run through them too
    size = 16
    k = (2 * np.arange(-1, size + 1) - size + 1) / size  # one vertex column and row beyond the image
    x, y = np.meshgrid(k, k)
    verts = np.stack([x.ravel(), y.ravel(), -np.ones(x.size)], axis=1)
    m = len(k)
    faces = []
    for i in range(m - 1):
        for j in range(m - 1):
            a, b, c, d = i * m + j, i * m + j + 1, (i + 1) * m + j, (i + 1) * m + j + 1
            faces += [[a, b, d], [a, d, c]]
    grid = trimesh.Trimesh(verts, np.array(faces), process=False)
    E = look_at([0, 0, 0], [0, 0, -1], [0, 1, 0])[None]
    d_cam, _ = camera_directions(size, 90.0)
    assert np.allclose(d_cam[:, :2] / -d_cam[:, 2:], np.stack(np.meshgrid(k[1:-1], -k[1:-1]), -1).reshape(-1, 2))
    t, face = RayCaster([grid]).raster_pinhole(E, size, 90.0, 0.1, 10.0)
    assert (face >= 0).all()  # inclusive edges: no pixel falls between the triangles
    # and a finely tessellated closed surface: no hole inside its silhouette, from many sides
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    rc = RayCaster([ball])
    eyes = 0.3 * fibonacci_directions(24)
    E = np.stack([look_at(e, [0, 0, 0], [0, 0, 1] if abs(e[2]) < 0.29 else [0, 1, 0]) for e in eyes])
    _, face = rc.raster_pinhole(E, 96, 45.0, 0.05, 1.0)
    _, face_ref = rc.cast_pinhole(E, 96, 45.0, 0.05, 1.0)
    hit, ref = (face >= 0).reshape(24, 96, 96), (face_ref >= 0).reshape(24, 96, 96)
    inner = np.zeros_like(ref)  # pixels whose four neighbours the ray caster also sees hit
    inner[:, 1:-1, 1:-1] = (ref[:, 1:-1, 1:-1] & ref[:, :-2, 1:-1] & ref[:, 2:, 1:-1] & ref[:, 1:-1, :-2]
                            & ref[:, 1:-1, 2:])
    assert inner.sum() > 20000 and hit[inner].all() and np.mean(hit == ref) > 0.999


def test_raster_clips_at_the_near_plane_and_skips_degenerate_faces():
    from ngdata.raycast import RayCaster, camera_hits, look_at

    # a large triangle running from behind the eye to far in front of it, a zero-area face and a box
    tri = trimesh.Trimesh([[-0.3, -0.05, 0.5], [0.3, -0.05, 0.5], [0.0, -0.02, -1.5]], [[0, 1, 2]], process=False)
    flat = trimesh.Trimesh([[0.0, 0.0, -0.5], [0.01, 0.0, -0.5], [0.02, 0.0, -0.5]], [[0, 1, 2]], process=False)
    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    box.apply_translation([0.05, 0.05, -0.6])
    rc = RayCaster([tri, flat, box])
    E = look_at([0, 0, 0], [0, 0, -1], [0, 1, 0])[None]
    near, far = 0.2, 1.0
    t, face = rc.raster_pinhole(E, 64, 60.0, near, far)
    t_ref, face_ref = rc.cast_pinhole(E, 64, 60.0, near, far)
    assert (face_ref >= 0).sum() > 500 and (rc.face_label[face[face >= 0]] == 0).sum() > 100
    assert np.mean((face >= 0) == (face_ref >= 0)) > 0.995 and np.mean(face == face_ref) > 0.995
    assert 1 not in rc.face_label[face[face >= 0]]  # no area: never seen
    depth = camera_hits(rc, E, 64, 60.0, near, far, method="raster").depth
    assert depth.min() >= near - 1e-6 and depth.max() <= far + 1e-6  # clipped to [near, far]
    assert depth.min() < near + 0.01 and depth.max() > near + 0.4  # seen from the near plane on


def test_look_at_batch_is_look_at_bit_for_bit():
    from ngdata.raycast import look_at, look_at_batch
    from ngdata.views import _fibonacci_cameras

    rng = np.random.default_rng(3)
    for _ in range(5):
        centre, distance = rng.normal(size=3) * 0.1, rng.uniform(0.05, 2.0)
        eyes, ups = _fibonacci_cameras(centre, distance, 64)
        ref = np.stack([look_at(e, centre, u) for e, u in zip(eyes, ups, strict=True)])
        assert look_at_batch(eyes, centre, ups).tobytes() == ref.tobytes()
    with pytest.raises(ValueError, match="parallel"):
        look_at_batch([[0, 0, 1.0]], [0, 0, 0], [0, 0, 1.0])


# ------------------------------------------------------------------------------------ render_views
@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_points_lie_on_the_surface_their_label_names(renderer):
    box, ball = _box_and_ball()
    views = render_views([box, ball], n_views=16, size=64, voxel_m=0.002, renderer=renderer)
    assert len(views.points) > 500 and views.extrinsics.shape == (16, 4, 4)
    assert set(np.unique(views.labels)) == {0, 1}
    dist = np.stack([np.abs(SignedDistance(m.vertices, m.faces)(views.points)) for m in (box, ball)], axis=1)
    on_label = dist[np.arange(len(dist)), views.labels]
    assert on_label.max() < 1e-6  # exact hits: on that mesh, to float32 precision
    assert (dist[np.arange(len(dist)), 1 - views.labels] > 1e-4).all()  # and not on the other one
    p = views.points[views.labels == 0]  # every face of the box was seen by some camera
    for axis, half in enumerate((0.03, 0.02, 0.04)):
        if axis == 0:
            assert (p[:, 0] < -half + 1e-3).any()  # the +x face is hidden by the ball partly
        else:
            assert (p[:, axis] > half - 1e-3).any() and (p[:, axis] < -half + 1e-3).any()


def _hand_and_ball():
    from ngdata.hands import load_hand

    hand = load_hand("panda")
    links = hand.link_meshes_posed(np.eye(4), hand.preset("mid"))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.02)
    return [ball, *links.values()]


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_labels_and_surfaces_of_a_posed_hand(renderer):
    meshes = _hand_and_ball()
    views = render_views(meshes, n_views=8, size=48, voxel_m=None, renderer=renderer)
    assert set(np.unique(views.labels)) <= set(range(len(meshes))) and len(np.unique(views.labels)) >= 3
    rng = np.random.default_rng(0)
    for i in np.unique(views.labels):
        pts = views.points[views.labels == i]
        pts = pts[rng.permutation(len(pts))[:300]]
        # trimesh's exact closest point (Warp's closest-point query can miss the closest face of a
        # long sliver triangle, as the Panda's palm has, by ~0.1 mm)
        _, d, _ = trimesh.proximity.closest_point(meshes[i], pts)
        assert d.max() < 1e-6, (i, d.max())


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_normals_are_unit_face_the_camera_and_are_the_face_normals(renderer):
    box, ball = _box_and_ball()
    views = render_views([box, ball], n_views=16, size=64, voxel_m=0.002, renderer=renderer)
    p, n = views.points, views.normals
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    eyes = _eyes(views.extrinsics)[views.camera]
    assert (np.einsum("ij,ij->i", n, eyes - p) > 0).all()  # towards the camera that saw the point
    for i, mesh in enumerate((box, ball)):
        sel = views.labels == i
        _, _, face = SignedDistance(mesh.vertices, mesh.faces).query(p[sel])
        agree = np.einsum("ij,ij->i", n[sel], mesh.face_normals[face])
        # closed meshes seen from outside: the camera side is the outward side, so the same sign;
        # a point within float error of an edge may find the neighbour face as its closest
        assert np.mean(agree > 1 - 1e-6) > 0.995 and (agree > 0).all()


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_silhouette_pixels_are_kept(renderer):
    box, _ = _box_and_ball()
    views = render_views([box], n_views=4, size=32, voxel_m=None, renderer=renderer)
    # every pixel that sees the box gives a point: the count is the rays that hit, view by view
    from ngdata.raycast import RayCaster

    caster = RayCaster([box])
    find = caster.raster_pinhole if renderer == "raster" else caster.cast_pinhole
    t, face = find(views.extrinsics, 32, 45.0, 1e-3, 10.0)
    assert len(views.points) == int((face >= 0).sum())


def test_raster_is_the_default_of_render_views():
    import inspect

    assert inspect.signature(render_views).parameters["renderer"].default == "raster"
    box, ball = _box_and_ball()
    a = render_views([box, ball], n_views=4, size=32)
    b = render_views([box, ball], n_views=4, size=32, renderer="raster")
    assert a.points.tobytes() == b.points.tobytes()


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_render_views_is_deterministic_whatever_the_thread_count(monkeypatch, renderer):
    box, ball = _box_and_ball()
    runs = []
    for threads in ("1", "2", "2"):
        monkeypatch.setenv("NGDATA_THREADS", threads)
        runs.append(render_views([box, ball], n_views=8, size=64, voxel_m=0.002, renderer=renderer))
    for other in runs[1:]:
        for name in ("points", "normals", "labels", "camera", "intrinsics", "extrinsics"):
            a, b = getattr(runs[0], name), getattr(other, name)
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name


def test_tiny_renderer_still_renders():
    pytest.importorskip("pybullet")
    box, ball = _box_and_ball()
    views = render_views([box, ball], n_views=16, size=96, voxel_m=0.002, renderer="tiny")
    assert len(views.points) > 500 and set(np.unique(views.labels)) == {0, 1}
    for i, mesh in enumerate((box, ball)):
        d = SignedDistance(mesh.vertices, mesh.faces)(views.points[views.labels == i])
        assert np.percentile(np.abs(d), 95) < 0.002  # depth buffer: on the surface within a few mm
    np.testing.assert_allclose(np.linalg.norm(views.normals, axis=1), 1.0, atol=1e-6)


def test_a_bad_renderer_name_is_a_one_line_error():
    from ngdata.build import BuildPlan
    from ngdata.views import render_partial

    box, _ = _box_and_ball()
    msg = r"render.renderer='nope': use raster, raycast, tiny, egl or auto"
    with pytest.raises(NgDataError, match=msg):
        render_views([box], n_views=2, size=16, renderer="nope")
    with pytest.raises(NgDataError, match=msg):
        render_partial(box, np.eye(4), renderer="nope")
    plan = BuildPlan()
    assert plan.render.renderer == "raster"
    plan.render.renderer = "nope"
    with pytest.raises(NgDataError, match=r"render.renderer='nope': use raster, raycast, tiny, egl or auto"):
        plan.check()


def test_raycast_runs_without_pybullet(monkeypatch):
    # importing the rendering modules never imports PyBullet ...
    code = ("import sys; sys.modules['pybullet'] = None; import ngdata.raycast, ngdata.views, ngdata.render; "
            "assert 'pybullet' not in [m for m in sys.modules if sys.modules[m] is not None]")
    subprocess.run([sys.executable, "-c", code], check=True)
    # ... and the ray-cast paths run with it blocked
    monkeypatch.setitem(sys.modules, "pybullet", None)
    from ngdata.render import PALETTE, render
    from ngdata.views import render_partial

    box, ball = _box_and_ball()
    assert len(render_views([box, ball], n_views=4, size=32).points) > 100
    T = np.eye(4)
    T[2, 3] = 0.04
    assert len(render_partial(box, T, size=48, depth_noise_m=0.0).points) > 20
    assert len(render_partial(box, T, size=48, depth_noise_m=0.0, renderer="raster").points) > 20
    assert render([(box, PALETTE["object"])], size=32).shape == (32, 32, 3)
    with pytest.raises(ImportError):
        render_views([box], n_views=2, size=16, renderer="tiny")


# ---------------------------------------------------------------------------------- render_partial
def test_raycast_partial_cloud_is_the_placed_object_seen_from_one_side():
    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=[0.1, 0.06, 0.2])
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.rotation_matrix(0.3, [0, 0, 1])[:3, :3]
    T[:3, 3] = [0.02, -0.01, 0.1]  # standing on the table
    clean = render_partial(box, T, elevation_deg=30, azimuth_deg=10, depth_noise_m=0.0, size=96)
    placed = box.copy()
    placed.apply_transform(T)
    d = SignedDistance(placed.vertices, placed.faces)(clean.points)
    assert len(clean.points) > 300 and np.abs(d).max() < 1e-6  # object points only, on its surface
    assert clean.points[:, 2].min() > -1e-6  # no table points
    eye = _eyes(clean.extrinsics[None])[0]
    _, _, face = SignedDistance(placed.vertices, placed.faces).query(clean.points)
    assert (np.einsum("ij,ij->i", placed.face_normals[face], eye - clean.points) > 0).all()  # the camera's side
    again = render_partial(box, T, elevation_deg=30, azimuth_deg=10, depth_noise_m=0.0, size=96)
    assert again.points.tobytes() == clean.points.tobytes()


def test_partial_cloud_sees_only_the_object_from_one_side():
    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=[0.1, 0.06, 0.2])
    T = np.eye(4)
    T[2, 3] = 0.1  # standing on the table
    for renderer in ("raycast", "tiny"):
        clean = render_partial(box, T, elevation_deg=30, azimuth_deg=0, depth_noise_m=0.0, renderer=renderer)
        local = clean.points - T[:3, 3]
        d = SignedDistance(box.vertices, box.faces)(local)
        assert len(local) > 300 and np.percentile(np.abs(d), 99) < 0.002
        side = local[:, 2] < 0.1 - 0.002  # below the top face, which the camera (up at +x) also sees
        assert side.sum() > 100 and local[side, 0].min() > 0.05 - 0.002  # the +x face only, never the back
        assert local[:, 2].min() > -0.1 - 0.002  # no table points
        noisy = render_partial(box, T, elevation_deg=30, azimuth_deg=0, depth_noise_m=0.003,
                               rng=np.random.default_rng(0), renderer=renderer)
        dn = SignedDistance(box.vertices, box.faces)(noisy.points - T[:3, 3])
        assert 0.0015 < np.std(dn) < 0.0045  # the noise level shows in the distances to the surface


def test_tiny_partial_points_lie_on_the_surface():
    """TinyRenderer's depth unprojection uses its pixel convention: no half-pixel shift of the cloud."""
    from ngdata.views import render_partial

    box = trimesh.creation.box(extents=[0.08, 0.06, 0.16])
    T = np.eye(4)
    T[:3, 3] = [0.05, -0.02, 0.08]
    for size, azimuth in ((128, 30.0), (200, 120.0)):
        cloud = render_partial(box, T, azimuth_deg=azimuth, depth_noise_m=0.0, size=size, renderer="tiny")
        d = np.abs(trimesh.proximity.signed_distance(box, cloud.points - T[:3, 3]))
        assert d.mean() < 2e-4, (size, d.mean())  # was 1.0-1.8 mm with pixel-centre sampling


# --------------------------------------------------------------------------------- render pictures
def test_raycast_pictures_shade_the_mesh_colours_on_white():
    from ngdata.render import AMBIENT, render
    from ngdata.render import render_views as picture_views

    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    red = (0.9, 0.1, 0.1, 1.0)
    im = render([(box, red)], azimuth_deg=30, elevation_deg=20, size=64)
    assert im.shape == (64, 64, 3) and im.dtype == np.uint8
    assert (im[0, 0] == 255).all() and (im[-1, -1] == 255).all()  # background
    drawn = (im != 255).any(axis=-1)
    assert 0.1 < drawn.mean() < 0.9
    px = im[drawn].astype(float)
    assert (px[:, 0] > 3 * px[:, 1]).all()  # the mesh's hue, shaded
    lit = px[:, 0] / (255 * 0.9)
    assert lit.min() >= AMBIENT - 0.01 and lit.max() <= 1.0 + 1e-6 and np.ptp(lit) > 0.1  # faces differ
    assert picture_views([(box, red)], size=32, title="box").shape == (28 + 32, 4 * 32, 3)
    half = render([(box, (0.9, 0.1, 0.1, 0.5))], azimuth_deg=30, elevation_deg=20, size=64)
    assert (half[drawn].astype(int) >= im[drawn].astype(int)).all()  # alpha blends towards white
    with pytest.raises(NgDataError, match="renderer='nope'"):
        render([(box, red)], size=16, renderer="nope")


def test_tiny_pictures_still_render():
    pytest.importorskip("pybullet")
    from ngdata.render import render

    box = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    ray = render([(box, (0.9, 0.1, 0.1, 1.0))], size=64)
    tiny = render([(box, (0.9, 0.1, 0.1, 1.0))], size=64, renderer="tiny")
    assert tiny.shape == ray.shape == (64, 64, 3)
    # the same camera: the silhouettes agree but for the pixel convention at the edges
    assert np.mean((tiny != 255).any(-1) == (ray != 255).any(-1)) > 0.95
