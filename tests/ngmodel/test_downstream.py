"""Transfer and pose runs end to end on the tiny store's smoke model; bad requests are named."""

import json
from pathlib import Path

import numpy as np
import pytest

from ngdata.errors import NgDataError, UnknownNameError
from ngmodel.downstream import PoseRunConf, TransferConf, run_pose, run_transfer
from ngmodel.errors import NgModelError
from ngmodel.infer import InferConf
from ngmodel.pose import PoseConf


def _transfer(run, out, **kw):
    return TransferConf(checkpoint=str(run), out=str(out), infer=InferConf(iterations=20, samples=1000), **kw)


def test_transfer_matrix_executes_every_transferred_grasp(smoke_run, tmp_path):
    r = run_transfer(_transfer(smoke_run, tmp_path))
    hands = r["hands"]
    assert set(r["matrix"]) == {f"{s}->{t}" for s in hands for t in hands}
    for c in r["matrix"].values():
        assert 0 <= c["similarity"] <= c["oracle_similarity"] + 1e-12 <= 1 + 1e-12  # the oracle is the best
        assert 0 <= c["execution_success"] <= 1
    assert len(r["grasps"]) == r["test_grasps"] * len(hands)
    for g in r["grasps"]:
        assert g["reason"] in ("held", "slipped", "not lifted", "pushed off")
    saved = json.loads((tmp_path / "transfer.json").read_text())
    assert saved["matrix"] == r["matrix"]
    assert "Grasp transfer" in (tmp_path / "index.html").read_text()
    assert "\\begin{tabular}" in (tmp_path / "transfer.tex").read_text()


def test_transfer_query_ranks_the_target_hand_and_bad_requests_are_named(smoke_run, tiny_store, tmp_path):
    import shutil


    r = run_transfer(_transfer(smoke_run, tmp_path, source="barrett:0", target="fetch", top=3))
    d = [g["latent_l1"] for g in r["ranked"]]
    assert len(d) == 3 and d == sorted(d)
    # held_only (default): the ranking is the full ranking with the grasps that dropped left out. A
    # copy of the tiny store in which two of each target hand's grasps dropped (the store's own may
    # all hold)
    store = tmp_path / "dropped.zarr"
    shutil.copytree(tiny_store, store)
    from ngdata.store import editing

    with editing(store) as root:  # a deliberate edit: the store's digests are recorded again
        for target in ("fetch", "panda", "barrett"):
            held_array = root["cracker_box"][target]["sim_success"]
            flags = np.asarray(held_array[...], bool)
            flags[:2] = False
            held_array[...] = flags
    dropped = 0
    for target in ("fetch", "panda", "barrett"):
        kw = dict(source="fetch:0", target=target, top=1000, dataset=str(store))
        held = run_transfer(_transfer(smoke_run, tmp_path, **kw))["ranked"]
        every = run_transfer(_transfer(smoke_run, tmp_path, held_only=False, **kw))["ranked"]
        dropped += sum(not g["sim_success"] for g in every)
        if any(g["sim_success"] for g in every):
            assert [g["index"] for g in held] == [g["index"] for g in every if g["sim_success"]]
    assert dropped > 0  # dropped training grasps to leave out
    assert np.asarray(r["ranked"][0]["T_base"]).shape == (4, 4)
    with pytest.raises(NgModelError, match="trained on hands"):
        run_transfer(_transfer(smoke_run, tmp_path, source="barrett:0", target="allegro"))
    with pytest.raises(NgModelError, match="HAND:INDEX"):
        run_transfer(_transfer(smoke_run, tmp_path, source="barrett"))
    with pytest.raises(NgDataError, match="human"):
        run_transfer(_transfer(smoke_run, tmp_path, source="human:0"))
    bad = tmp_path / "cm.npz"
    np.savez(bad, points=np.random.default_rng(0).normal(size=(200, 3)) * 10.0, normals=np.ones((200, 3)) / 3 ** 0.5,
             labels=np.arange(200) % 2)
    with pytest.raises(NgModelError, match="expected metres"):
        run_transfer(_transfer(smoke_run, tmp_path, cloud=str(bad)))


def test_a_posed_hand_mesh_queries_transfer_in_any_frame_it_comes_in(smoke_run, tmp_path):
    from ngdata.hands import load_hand
    from ngmodel.downstream import _setup

    _, _, _, obj, _, _, _ = _setup(str(smoke_run), None, str(tmp_path))
    hd = obj.hand("barrett")
    mesh = load_hand("barrett").mesh(hd.array("T_base", 0), hd.array("q", 0))  # the store grasp, object frame
    in_object = tmp_path / "hand_o.ply"
    mesh.export(in_object)
    rng = np.random.default_rng(3)  # the same grasp seen from a camera: object at T_camera_object
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R * np.sign(np.linalg.det(R)), [0.1, -0.2, 0.6]
    in_camera = tmp_path / "hand_c.ply"
    mesh.copy().apply_transform(T).export(in_camera)
    np.savetxt(tmp_path / "T.txt", T)
    a = run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(in_object), target="fetch", top=3))
    b = run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(in_camera), object_pose=str(tmp_path / "T.txt"),
                               target="fetch", top=3))
    assert [g["index"] for g in a["ranked"]] == [g["index"] for g in b["ranked"]]
    assert np.allclose([g["latent_l1"] for g in a["ranked"]], [g["latent_l1"] for g in b["ranked"]], atol=1e-3)
    assert "hand mesh" in a["query"]
    assert a["figure"].endswith("transfer_hand_o_fetch.png") and Path(a["figure"]).stat().st_size > 1000
    with pytest.raises(NgModelError, match="expected metres"):  # the camera-frame mesh read as object frame
        run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(in_camera), target="fetch"))
    np.savetxt(tmp_path / "bad.txt", 2 * T)
    with pytest.raises(NgModelError, match="not a rigid transform"):
        run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(in_camera), object_pose=str(tmp_path / "bad.txt")))
    np.savetxt(tmp_path / "short.txt", np.eye(3))
    with pytest.raises(NgModelError, match="4 x 4"):
        run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(in_camera), object_pose=str(tmp_path / "short.txt")))
    with pytest.raises(NgModelError, match="one of source, cloud or hand_mesh"):
        run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(in_object), source="barrett:0"))
    with pytest.raises(NgModelError, match="no such file"):
        run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(tmp_path / "missing.ply")))
    with pytest.raises(NgModelError, match="no such file"):
        run_transfer(_transfer(smoke_run, tmp_path, cloud=str(tmp_path / "missing.npz")))
    (tmp_path / "junk.ply").write_text("not a mesh")
    with pytest.raises(NgModelError, match="hand_mesh="):
        run_transfer(_transfer(smoke_run, tmp_path, hand_mesh=str(tmp_path / "junk.ply")))


def test_pose_run_records_errors_and_pick_outcomes(smoke_run, tmp_path):
    conf = PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), poses=2, figures=1,
                       pose=PoseConf(iterations=15, contact_iterations=10, restarts=1, grid_deg=90, max_points=200))
    r = run_pose(conf)
    assert len(r["trials"]) == 2
    for t in r["trials"]:
        assert t["baseline"]["adds_mm"] >= 0 and t["baseline"]["rotation_deg"] <= 180
        if t["grasp"] is not None:
            assert isinstance(t["success_contact"], bool) and "contact" in t
            assert t["contact"]["region_adds_mm"] <= t["contact"]["region_add_mm"] + 1e-9
    s = r["summary"]
    failed = sum(not t["success_baseline"] for t in r["trials"])
    assert sum(s["failure_causes"].get("baseline", {}).values()) == failed
    assert 0 <= s["success_baseline"] <= 1 and 0 <= s["success_true_pose"] <= 1
    assert "pick success" in (tmp_path / "pose.md").read_text()
    assert r["figure"] and Path(r["figure"]).stat().st_size > 0  # a failure here is only a logged warning
    with pytest.raises(NgModelError, match="grasp_hand='human'"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), grasp_hand="human"))


def test_pose_run_under_the_kinect_model_with_an_object_that_differs(smoke_run, tmp_path):
    """observation=kinect and a perturbed object instance: the same paired trials, other clouds."""
    small = PoseConf(iterations=15, contact_iterations=10, restarts=1, grid_deg=90, max_points=200)
    kw = dict(checkpoint=str(smoke_run), poses=2, figures=0, pose=small)
    clean = run_pose(PoseRunConf(out=str(tmp_path / "clean"), **kw))
    real = run_pose(PoseRunConf(out=str(tmp_path / "real"), observation="kinect", object_scale_sigma=0.03,
                                object_bump_m=0.002, rest_by_drop=True, **kw))
    for t, c in zip(real["trials"], clean["trials"], strict=True):  # dropped: it settles near, not at, the rest
        assert not np.allclose(t["T_true"], c["T_true"])
    assert real["observed_object"]["bump_m"] == pytest.approx(0.002) and real["observed_object"]["scale"] != 1.0
    assert [t["points"] for t in real["trials"]] != [t["points"] for t in clean["trials"]]
    assert set(real["summary"]["mcnemar"]) == {"baseline_only", "contact_only", "p_value"}
    with pytest.raises(UnknownNameError, match="valid sensor models"):
        run_pose(PoseRunConf(out=str(tmp_path / "x"), observation="lidar", **kw))


def test_a_pose_query_estimates_one_observed_cloud_and_names_bad_ones(smoke_run, tmp_path):
    from ngdata.views import render_partial
    from ngmodel.downstream import _scene_poses, _setup

    _, _, _, obj, _, _, _ = _setup(str(smoke_run), None, str(tmp_path))
    mesh = obj.load_object().mesh
    T_true = _scene_poses(mesh, PoseRunConf(poses=1), np.random.default_rng(0))[0]
    cloud = render_partial(mesh, T_true, 0.6, 45.0, 0.0, 96, depth_noise_m=0.0, rng=np.random.default_rng(0))
    eye = -cloud.extrinsics[:3, :3].T @ cloud.extrinsics[:3, 3]
    np.savez(tmp_path / "obs.npz", points=cloud.points, eye=eye)
    small = PoseConf(iterations=15, contact_iterations=10, restarts=1, grid_deg=90, max_points=200)
    r = run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "obs.npz"), pose=small))
    T = np.asarray(r["T_baseline"])
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4)
    assert r["points"] == len(cloud.points) and set(r["seconds"]) == {"baseline", "contact"}
    if r["grasp"] is not None:  # the grasp to execute, in the table's frame under the with-contact pose
        assert np.asarray(r["T_world_base"]).shape == (4, 4) and len(r["q"]) == len(r["joint_names"])
    assert json.loads((tmp_path / "pose_obs.json").read_text())["T_baseline"] == r["T_baseline"]
    assert r["kept"] >= 1 and r["hypothesis_objective"] >= r["baseline_objective"] > 0
    assert isinstance(r["accepted"], bool) and r["fallback"] == (r["hypothesis"] >= r["kept"])
    if r["grasp"] is not None:
        assert r["contact_grasp_clear"] == (r["table_clearance_m"] >= PoseRunConf().clearance_m)
    np.save(tmp_path / "single.npy", cloud.points)
    with pytest.raises(NgModelError, match="not an .npz"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "single.npy")))
    (tmp_path / "text.npz").write_text("0 0 0\n1 1 1\n")
    with pytest.raises(NgModelError, match="not a NumPy .npz"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "text.npz")))
    np.savez(tmp_path / "lifted.npz", points=cloud.points + [0.0, 0.0, 1.5])  # e.g. in the camera's frame
    with pytest.raises(NgModelError, match="table's frame"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "lifted.npz")))
    np.savez(tmp_path / "eyelow.npz", points=cloud.points, eye=eye * [1.0, 1.0, -1.0])
    with pytest.raises(NgModelError, match="below the table"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "eyelow.npz")))
    np.savez(tmp_path / "few.npz", points=cloud.points[:5])
    with pytest.raises(NgModelError, match="at least 30"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "few.npz")))
    np.savez(tmp_path / "nopoints.npz", xyz=cloud.points)
    with pytest.raises(NgModelError, match="missing array 'points'"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "nopoints.npz")))
    np.savez(tmp_path / "eye.npz", points=cloud.points, eye=np.zeros(2))
    with pytest.raises(NgModelError, match="camera position"):
        run_pose(PoseRunConf(checkpoint=str(smoke_run), out=str(tmp_path), cloud=str(tmp_path / "eye.npz")))


def test_scene_poses_keep_only_graspable_resting_poses():
    import trimesh

    from ngmodel.downstream import _scene_poses

    mesh = trimesh.creation.box(extents=[0.04, 0.10, 0.20])
    conf = PoseRunConf(poses=12, stable_poses=6)

    def standing(T):  # the long (z) axis up
        return abs(T[2, 2]) > 0.99

    poses = _scene_poses(mesh, conf, np.random.default_rng(0), standing)
    assert len(poses) == 12 and all(standing(T) for T in poses)
    assert all(abs(np.min((np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3])[:, 2])) < 1e-9 for T in poses)
    everything = _scene_poses(mesh, conf, np.random.default_rng(0))
    assert not all(standing(T) for T in everything)  # lying flat is the most probable resting pose
    with pytest.raises(NgModelError, match="graspable_poses=false"):
        _scene_poses(mesh, conf, np.random.default_rng(0), lambda T: False)


def test_transfer_executes_in_the_most_probable_resting_pose_the_hand_clears():
    from types import SimpleNamespace

    from ngmodel.downstream import _clearance_pose

    # a "hand" of two points at z = -0.02 and z = +0.03 in the object frame
    hand = SimpleNamespace(pose=lambda T, q: SimpleNamespace(points=np.array([[[0, 0, -0.02], [0, 0, 0.03]]])))

    def lifted(dz):
        T = np.eye(4)
        T[2, 3] = dz
        return T

    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # upside down: the +0.03 point goes to -0.03
    poses = np.stack([lifted(0.0), lifted(0.035), lifted(0.05)])  # most probable first
    T, lo = _clearance_pose(poses, hand, np.eye(4), np.zeros(0), clearance_m=0.01)
    assert T[2, 3] == pytest.approx(0.035) and lo == pytest.approx(0.015)  # the first to clear 1 cm, not the most
    T, lo = _clearance_pose(poses, hand, np.eye(4), np.zeros(0), clearance_m=0.02)
    assert T[2, 3] == pytest.approx(0.05) and lo == pytest.approx(0.03)
    T, lo = _clearance_pose(np.stack([flip, lifted(0.0)]), hand, np.eye(4), np.zeros(0), clearance_m=0.01)
    assert lo == pytest.approx(-0.02) and T[2, 3] == 0.0  # none clears: the one that leaves the hand highest


def test_a_tilted_scene_turns_about_a_horizontal_axis_by_the_angle():
    from ngmodel.downstream import tilted

    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    out = tilted(T, azimuth_rad=0.4, angle_rad=np.radians(5))
    R = out[:3, :3]
    assert np.isclose(np.degrees(np.arccos((np.trace(R) - 1) / 2)), 5.0)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    assert abs(axis[2]) < 1e-12 and np.isclose(np.arctan2(axis[1], axis[0]), 0.4)  # horizontal, at the azimuth
    assert np.allclose(out[:3, 3], T[:3, 3])  # the table placement sets the position afterwards


def test_the_pose_summary_counts_kept_twins_and_fallbacks_apart():
    from ngmodel.downstream import summarise_pose

    def row(h, fallback, grasp):
        return {"hypothesis": h, "fallback": fallback, "grasp": grasp, "seconds_baseline": 1.0,
                "success_baseline": grasp is not None, "success_contact": False, "success_true_pose": True}

    s = summarise_pose([row(0, False, 1), row(1, False, 2), row(2, True, 3), row(0, False, None)])
    assert (s["with_grasp"], s["twin_used"], s["fallback_used"]) == (3, 1, 1)
    assert s["success_baseline"] == 0.75 and s["success_baseline_reachable"] == 1.0


def test_each_failed_pick_gets_one_cause_and_the_summary_counts_them():
    from ngmodel.downstream import failure_cause, summarise_pose

    def row(grasp=1, base=False, true=True, rot=5.0, off=2.0, reason="slipped"):
        err = {"rotation_deg": rot, "translation_mm": 3.0, "add_mm": 3.0, "adds_mm": 2.0, "region_add_mm": off,
               "region_adds_mm": off}
        return {"grasp": grasp, "success_baseline": base, "success_contact": False, "success_true_pose": true,
                "baseline": err, "contact": err, "reason_baseline": reason, "reason_contact": reason,
                "seconds_baseline": 1.0, "hypothesis": 0}

    assert failure_cause(row(base=True), "baseline") is None
    assert failure_cause(row(grasp=None), "baseline") == "no reachable grasp"
    assert failure_cause(row(true=False, off=50.0), "baseline") == "fails at the true pose"  # the scene first
    assert failure_cause(row(rot=178.0, off=25.0), "baseline") == "off at the contacts, turned"
    assert failure_cause(row(rot=4.0, off=25.0), "baseline") == "off at the contacts, slid"
    assert failure_cause(row(off=4.0, reason="pushed off"), "contact") == "near, but pushed off"
    s = summarise_pose([row(base=True), row(rot=178.0, off=25.0), row(rot=170.0, off=30.0), row(off=1.0)])
    assert s["failure_causes"]["baseline"] == {"off at the contacts, turned": 2, "near, but slipped": 1}
    assert sum(s["failure_causes"]["contact"].values()) == 4  # every failed with-contact pick, once
    assert s["baseline"]["region_adds_mm_median"] == pytest.approx(13.5)  # of 2, 25, 30, 1


def test_the_contact_region_error_is_where_the_hand_touches():
    from ngmodel.pose import contact_region, pose_errors

    pts = np.array([[0.05, 0, 0], [-0.05, 0, 0], [0, 0.05, 0], [0, -0.05, 0]], float)
    phi = np.array([1.0, 0.0, 0.0, 0.0])
    region = contact_region(phi, least=1)
    assert region.tolist() == [True, False, False, False]
    assert contact_region(np.zeros(4), least=2).sum() == 2  # a light touch still has a region
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.01]  # 1 cm up
    e = pose_errors(T, np.eye(4), pts, np.zeros(3), region)
    assert e["region_add_mm"] == pytest.approx(10.0) and e["region_adds_mm"] == pytest.approx(10.0)
    half = np.diag([-1.0, -1.0, 1.0, 1.0])  # a half-turn twin: the region lands on the opposite point
    e = pose_errors(half, np.eye(4), pts, np.zeros(3), region)
    assert e["region_add_mm"] == pytest.approx(100.0) and e["region_adds_mm"] == pytest.approx(0.0)
    assert "region_add_mm" not in pose_errors(T, np.eye(4), pts, np.zeros(3))


def test_the_pose_figure_shows_failed_picks_first():
    from ngmodel.downstream import _outcome, figure_trials

    def row(base, contact, reason="held"):
        return {"success_baseline": base, "success_contact": contact, "reason_baseline": reason if base else "slipped",
                "reason_contact": reason if contact else "pushed off"}

    trials = [row(True, True), row(True, False), row(True, True), row(False, True), row(False, False)]
    assert figure_trials(trials, 3) == [1, 3, 4]  # the three failures, drawn in trial order
    assert figure_trials(trials, 4) == [0, 1, 3, 4]  # then the first held trial
    assert figure_trials(trials, 0) == [] and figure_trials([], 3) == []
    assert _outcome(trials[1]) == "baseline held, with contact pushed off"
    none = {"reason_baseline": "no reachable grasp", "reason_contact": "no reachable grasp"}
    assert _outcome(none) == "no reachable grasp"


def test_estimate_falls_back_to_a_far_twin_only_when_allowed(monkeypatch):
    """_estimate on a stub context: the kept hypothesis leaves no grasp, a fallback twin does."""
    from types import SimpleNamespace

    import ngmodel.downstream as ds
    from ngmodel.pose import PoseEstimate

    T0, T1, T2 = (np.eye(4) for _ in range(3))
    T1[:3, 3], T2[:3, 3] = [0.0, 0.0, 0.1], [0.0, 0.0, 0.2]
    base = PoseEstimate(T0.copy(), 0.001, 1, True, alternatives=[(T0, 0.001)], fallbacks=[(T1, 0.004), (T2, 0.05)])
    monkeypatch.setattr(ds, "estimate_baseline", lambda *a, **k: PoseEstimate(
        base.T_world_object.copy(), base.objective, 1, True, list(base.alternatives), list(base.fallbacks)))
    monkeypatch.setattr(ds, "contact_points_world", lambda *a, **k: np.zeros((0, 3)))
    monkeypatch.setattr(ds, "refine_with_contact", lambda module, z, pts, matched, start, *a, **k: PoseEstimate(
        start.T_world_object.copy(), start.objective, 1, True))
    reach = {0.1: 4, 0.2: 5}  # the grasp each pose (by its height) leaves reachable
    ctx = SimpleNamespace(points_m=np.zeros((4, 3)), z_any=None, centre=np.zeros(3), radius=0.1, axes=np.eye(3),
                          rest_rotations=None, phi=np.zeros((9, 3)), codes=np.zeros((9, 2)), rows=np.arange(9),
                          choose=lambda T: reach.get(round(float(T[2, 3]), 3)))
    obj = SimpleNamespace(offset_m=np.zeros(3), scale_m=0.2)
    pts = np.random.default_rng(0).normal(0, 0.02, (50, 3))

    def run(**kw):
        conf = PoseRunConf(snap_to_rest=False, rest_on_table=False, **kw)
        return ds._estimate(ctx, None, obj, pts, None, conf, [0, 0])

    e = run()
    assert (e.h, e.g, e.kept, e.fallback, e.objective) == (1, 4, 1, True, 0.004)
    r = e.record()
    assert r["objective_ratio"] == 4.0 and r["fallback"] and r["accepted"]
    assert np.allclose(e.base.T_world_object, T1) and np.allclose(e.refined.T_world_object, T1)
    e = run(twin_fallback=False)
    assert (e.h, e.g, e.fallback, e.refined) == (0, None, False, None)
    e = run(twin_fallback_max_ratio=3.0)  # both twins fit too badly to be tried
    assert (e.g, len(e.hyps)) == (None, 1)
    reach.pop(0.1)
    e = run()  # the first fallback leaves no grasp either, and the second fits 50 x worse than the best
    assert e.g is None and len(e.hyps) == 2
    e = run(twin_fallback_max_ratio=100.0)
    assert (e.h, e.g, e.objective) == (2, 5, 0.05)
