"""The downstream tasks of the paper: grasp transfer between hands and 6D pose with grasp contact.

Both are judged by executing grasps in PyBullet (:mod:`ngdata.pick`: object on a table,
free-floating hand: standoff, 10 approach waypoints, close, lift 10 cm, hold 2 s).

- :func:`run_transfer`: every test grasp of every hand is a demonstration; its latent code
  (inferred from its SDF samples, or read from ``ngmodel eval``'s ``codes_test.pt``) retrieves the
  nearest training grasp of each target hand (L1 in latent space), among those that held in the
  store's physics check (``held_only``). Per (source, target) pair: the
  contact-map similarity of that top-1 grasp to the demonstration (1 - L1 distance normalised as in
  the retrieval table), the oracle's (the best target training grasp by contact map, Near GT@1
  restricted to the same candidates) and the pick success of executing the transferred grasp. The object
  rests in the most probable of its resting poses that the grasp's hand clears.
  :func:`transfer_query` answers one query (a store grasp or a posed cloud from a file).
- :func:`run_pose`: seeded table-top poses of the object (by default only resting poses from
  which some held Fetch training grasp can be executed), one noisy single-view cloud each;
  baseline and with-contact estimates (:mod:`ngmodel.pose`); the Fetch training grasp nearest to
  the gripper's current position under the baseline estimate is executed through each estimate;
  the oracle applies the same rule with the true pose (how often the rule's grasp itself works).
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ngdata.pick import PickSettings, pick_simulator, place_on_table, stable_poses
from ngmodel.errors import NgModelError, require, require_number
from ngmodel.infer import InferConf, infer_latents, sdf_samples_from_cloud
from ngmodel.metrics import l1_distances
from ngmodel.pose import (
    PoseConf,
    PoseEstimate,
    Scene,
    check_cloud,
    contact_points_world,
    contact_region,
    estimate_baseline,
    match_contacts,
    pose_errors,
    refine_with_contact,
    rest_on_table,
    snap_to_rest,
    typical_code,
)

log = logging.getLogger(__name__)


@dataclass
class TransferConf:
    """``ngmodel transfer``: evaluate transfer over all test grasps, or answer one query."""

    checkpoint: str = "outputs/train/demo/cracker_box"
    dataset: str | None = None  # default: the checkpoint's store
    out: str | None = None  # default: <run folder>/eval
    codes: str | None = None  # codes_test.pt of `ngmodel eval` (default: <out>/codes_test.pt if it matches)
    source: str | None = None  # one query: HAND:INDEX of a store grasp (e.g. human:3)
    cloud: str | None = None  # one query: .npz with points, normals (metres), labels (0 object, > 0 hand)
    hand_mesh: str | None = None  # one query: a posed hand mesh file (OBJ/STL/PLY/GLB, metres); the
    # object's surface is added from its own mesh
    object_pose: str | None = None  # 4 x 4 pose of the object in the frame the cloud or hand mesh is
    # given in (T_frame_object; .npy or a whitespace text file); default: they are in the object frame
    query_points: int = 4000  # hand_mesh: surface points sampled from the hand, and as many from the object
    target: str = "fetch"  # target hand of a query
    top: int = 5  # grasps listed per query
    held_only: bool = True  # retrieve among the target hand's grasps that held in the store's physics
    # check (all of them where none did); false: among all, as the paper
    execute: bool = True  # pick test of every transferred grasp
    stable_poses: int = 8  # resting poses considered for execution, most probable first
    clearance_m: float = 0.01  # execution uses the first resting pose whose table the grasp's hand
    # clears by this much (else the one it clears most)
    infer: InferConf = field(default_factory=InferConf)
    pick: PickSettings = field(default_factory=PickSettings)
    seed: int = 0

    def check(self) -> TransferConf:
        """Refuse settings that make no sense, and queries given in a way that would be ignored, before the
        checkpoint is loaded (one line naming the setting)."""
        require_number("top", self.top, 1, whole=True)
        require_number("query_points", self.query_points, 10, whole=True)
        require_number("stable_poses", self.stable_poses, 1, whole=True)
        require_number("clearance_m", self.clearance_m)
        require_number("seed", self.seed, 0, whole=True)
        self.infer.check()
        given = [k for k in ("source", "cloud", "hand_mesh") if getattr(self, k)]
        if len(given) > 1:
            raise NgModelError(f"{' and '.join(given)} given: a query is one of source, cloud or hand_mesh")
        if self.object_pose and not (self.cloud or self.hand_mesh):
            raise NgModelError(f"object_pose={self.object_pose} "
                               + (f"with source={self.source}: a store grasp is in the object frame already; "
                                  if self.source else "without a query: ")
                               + "object_pose places a cloud= or hand_mesh= query (drop it)")
        return self


@dataclass
class PoseRunConf:
    """``ngmodel pose``: pose estimation and the pick test (the paper's Table 2 analog)."""

    checkpoint: str = "outputs/train/demo/cracker_box"
    dataset: str | None = None
    out: str | None = None  # default: <run folder>/eval
    poses: int = 20  # table-top poses (trials) per object
    seed: int = 0
    depth_noise_m: float = 0.002  # observation=clean: Gaussian noise along each ray
    observation: str = "clean"  # the depth sensor (ngdata.sensor.SENSORS): clean (exact view + depth_noise_m)
    # or kinect (depth- and angle-dependent noise, quantised disparity, lost and flying pixels, table leftovers)
    object_scale_sigma: float = 0.0  # the observed object's scale differs from the model's by N(0, sigma^2)
    object_bump_m: float = 0.0  # ... and its surface by a smooth random field of this amplitude
    object_bump_wavelength_m: float = 0.05
    rest_by_drop: bool = False  # each scene's object is let go tilted by up to drop_tilt_deg off its resting
    # pose, 2 cm above the table, and the pose it settles in (MuJoCo) is the truth: rests near, not at, the
    # model's stable poses (false: placed exactly in them)
    drop_tilt_deg: float = 20.0
    camera_distance_m: float = 0.6
    camera_elevation_deg: float = 45.0
    image_size: int = 160
    xy_range_m: float = 0.05  # object centre uniform in a square of this half-width
    stable_poses: int = 3  # resting poses drawn from (most probable first)
    rest_tilt_deg: float = 0.0  # each scene's resting pose tilted by this much about a random horizontal
    # axis (then set on the table): the tabletop estimator starts from, and snaps to, the model's own
    # resting orientations, which are the scenes' exactly unless tilted; a real object settles near them
    graspable_poses: bool = True  # draw only resting poses in which some held training grasp of
    # grasp_hand clears the table (a pose no grasp can reach says nothing about pose estimation)
    home_m: list[float] = field(default_factory=lambda: [0.35, 0.0, 0.35])  # the gripper's current position
    grasp_hand: str = "fetch"
    clearance_m: float = 0.005  # a grasp whose hand comes closer to the table (under the estimate) is skipped
    rest_on_table: bool = True  # both estimates are moved along z until the object touches the table
    # (ngmodel.pose.rest_on_table); false: the fits as they come
    estimator: str = "tabletop"  # the name of the estimator preset (conf/estimator/), a label for the reports
    # (the settings themselves are pose.* and snap_to_rest, recorded in full beside it):
    # "tabletop" (the object rests on the known table in view of a known camera) or "grid" (the paper's
    # grid search on the object term alone)
    snap_to_rest: bool = True  # both estimates are first turned to the nearest of the object's resting
    # orientations (rest_poses stable poses, any yaw; ngmodel.pose.snap_to_rest)
    rest_poses: int = 8  # the resting orientations for snap_to_rest and pose.init=rest
    snap_refit: bool = True
    twin_fallback: bool = True  # where no kept hypothesis (the estimate and the twins within
    # pose.twin_tolerance) leaves a reachable grasp, the other twins are tried too, best objective first:
    # a robot acts on the best hypothesis it can act on (false: such a trial has no grasp)
    twin_fallback_max_ratio: float = 10.0  # but only twins whose objective is within this x the best
    figures: int = 3  # trials drawn in fig/pose.png, failed picks first
    cloud: str | None = None  # one query instead of the trials: .npz with `points` (N, 3), an observed cloud of
    # the object in the table's frame (metres, z up, the table at z = 0), and optionally `eye` (3,), the camera
    # position (for pose.depth_shifts and the silhouette term); writes the estimates and the grasp to execute
    # (pose_<name>.json)
    pose: PoseConf = field(default_factory=PoseConf)
    pick: PickSettings = field(default_factory=PickSettings)

    def check(self) -> PoseRunConf:
        """Refuse settings no pose run can use (a zero-pixel image, a negative noise, a camera at the object's
        centre, ...) before the checkpoint is loaded, with one line naming the setting."""
        require_number("poses", self.poses, 1, whole=True)
        require_number("seed", self.seed, 0, whole=True)
        require_number("depth_noise_m", self.depth_noise_m, 0)
        require_number("object_scale_sigma", self.object_scale_sigma, 0)
        require_number("object_bump_m", self.object_bump_m, 0)
        require_number("object_bump_wavelength_m", self.object_bump_wavelength_m, 1e-3)
        require_number("drop_tilt_deg", self.drop_tilt_deg, 0)
        if self.observation != "clean":
            from ngdata.sensor import sensor_model

            sensor_model(self.observation)  # UnknownNameError lists the sensor models
        require_number("camera_distance_m", self.camera_distance_m, 0, low_open=True)
        require_number("camera_elevation_deg", self.camera_elevation_deg, 0, 90, low_open=True)
        require_number("image_size", self.image_size, 16, whole=True)
        require_number("xy_range_m", self.xy_range_m, 0)
        require_number("stable_poses", self.stable_poses, 1, whole=True)
        require_number("rest_tilt_deg", self.rest_tilt_deg, 0, 90)
        require_number("clearance_m", self.clearance_m)
        require_number("rest_poses", self.rest_poses, 1, whole=True)
        require_number("twin_fallback_max_ratio", self.twin_fallback_max_ratio, 1)
        require_number("figures", self.figures, 0, whole=True)
        home = list(self.home_m)
        require(len(home) == 3 and all(isinstance(x, int | float) and np.isfinite(x) for x in home), "home_m", home,
                "must be the gripper's position, 3 numbers in metres")
        self.pose.check()
        return self


def _setup(checkpoint: str, dataset: str | None, out: str | None):
    from ngdata.store import open_dataset
    from ngmodel.data import load_scenes
    from ngmodel.evaluate import check_model_matches, load_model, resolve_checkpoint

    ckpt = resolve_checkpoint(checkpoint)
    module = load_model(ckpt)
    hp = module.hparams
    path = dataset or hp.get("dataset")
    if not path:
        raise NgModelError(f"{ckpt}: the checkpoint does not record its dataset; pass dataset=PATH")
    ds = open_dataset(path)
    name = hp.get("object")
    hands = list(hp.get("hands"))
    if name not in ds.objects:
        check_model_matches(module, ds, name, [], ckpt)
    train = load_scenes(ds, name, "train", hands)
    check_model_matches(module, ds, name, train.labels(), ckpt)
    from ngdata.paths import check_out_dir

    folder = check_out_dir(Path(out) if out else ckpt.parent.parent / "eval", "out")
    (folder / "fig").mkdir(parents=True, exist_ok=True)
    return ckpt, module, ds, ds.object(name), train, hands, folder


def _clearance_pose(rest_poses: np.ndarray, hand, T_base: np.ndarray, q: np.ndarray,
                    clearance_m: float = 0.01) -> tuple[np.ndarray, float]:
    """The resting pose to execute a grasp in, and the hand's height above the table in it (m).

    ``rest_poses`` (k, 4, 4), most probable first: the first one in which the grasp's hand stays
    ``clearance_m`` above the table; where none does, the one that leaves the hand highest."""
    pts = hand.pose(T_base, q).points[0]  # (N, 3) object frame
    lows = [float((pts @ T[:3, :3].T + T[:3, 3])[:, 2].min()) for T in rest_poses]
    for T, lo in zip(rest_poses, lows, strict=True):
        if lo >= clearance_m:
            return T, lo
    k = int(np.argmax(lows))
    return rest_poses[k], lows[k]


def _candidates(train, t: int, tdata, held_only: bool) -> np.ndarray:
    """Rows of the training table that transfer may return for target hand ``t`` (store data
    ``tdata``): its grasps, only those that held in the store's physics check if ``held_only``
    (all of them where none held)."""
    cand = np.flatnonzero(train.hand.numpy() == t)
    if held_only:
        held = tdata.array("sim_success")[train.index.numpy()[cand]].astype(bool)
        if held.any():
            return cand[held]
        log.warning("no %s training grasp held in the store's physics check: transfer to it retrieves among all",
                    tdata.name)
    return cand


def _test_codes(conf: TransferConf, module, test, folder: Path) -> torch.Tensor:
    path = Path(conf.codes) if conf.codes else folder / "codes_test.pt"
    if path.exists():
        from ngmodel.evaluate import read_torch_file

        saved = read_torch_file(path, "codes")
        if list(saved.get("labels", [])) == test.labels():
            log.info("test codes from %s", path)
            return saved["codes"].float()
        if conf.codes:
            raise NgModelError(f"codes={path}: its grasps differ from the store's test grasps")
    z, _ = infer_latents(module, test.xyz, test.sdf, conf.infer)
    return z


def run_transfer(conf: TransferConf) -> dict:
    """Transfer every test grasp to every hand; the matrix of similarities and pick successes."""
    from ngdata.hands import load_hand
    from ngdata.physics import object_mass
    from ngmodel.data import load_scenes

    conf.check()
    if conf.source or conf.cloud or conf.hand_mesh:
        return transfer_query(conf)
    t0 = time.time()
    ckpt, module, ds, obj, train, hands, folder = _setup(conf.checkpoint, conf.dataset, conf.out)
    test = load_scenes(ds, obj.name, "test", hands)
    z_test = _test_codes(conf, module, test, folder).numpy()
    z_train = module.codes.weight.detach().float().numpy()
    dz = l1_distances(z_test, z_train)
    dphi = l1_distances(test.contact.numpy(), train.contact.numpy())
    sim = 1.0 - dphi / max(dphi.max(), 1e-12)
    ht = test.hand.numpy()
    mesh_obj = obj.load_object()
    mass = object_mass(mesh_obj)
    rest_poses = stable_poses(mesh_obj.mesh, n=conf.stable_poses, seed=conf.seed)
    from tqdm import tqdm

    cells, rows = {}, []
    bar = tqdm(total=len(hands) * len(test), desc="transfer", disable=None)
    for t, tname in enumerate(hands):
        tdata = obj.hand(tname)
        cand = _candidates(train, t, tdata, conf.held_only)
        hand = load_hand(tname) if conf.execute else None
        sim_ctx = pick_simulator(mesh_obj.mesh, mass, hand, conf.pick) if conf.execute else None
        try:
            for q in range(len(test)):
                top = cand[np.argmin(dz[q, cand])]
                oracle = cand[np.argmax(sim[q, cand])]
                i = int(train.index[top])
                row = {"source": hands[ht[q]], "source_index": int(test.index[q]), "target": tname,
                       "target_index": i, "latent_l1": float(dz[q, top]), "similarity": float(sim[q, top]),
                       "oracle_similarity": float(sim[q, oracle])}
                if sim_ctx is not None:
                    T_base, qj = tdata.array("T_base", i), tdata.array("q", i)
                    T_rest, clear = _clearance_pose(rest_poses, hand, T_base, qj, conf.clearance_m)
                    r = sim_ctx.pick(T_rest, T_rest @ T_base, qj)
                    row.update(executed=bool(r.success), reason=r.reason, table_clearance_m=clear)
                rows.append(row)
                bar.update()
        finally:
            if sim_ctx is not None:
                sim_ctx.close()
    bar.close()
    for s in hands:
        for t in hands:
            sel = [r for r in rows if r["source"] == s and r["target"] == t]
            c = {"similarity": float(np.mean([r["similarity"] for r in sel])),
                 "oracle_similarity": float(np.mean([r["oracle_similarity"] for r in sel])), "n": len(sel)}
            c["ratio_to_oracle"] = c["similarity"] / max(c["oracle_similarity"], 1e-12)
            if conf.execute:
                c["execution_success"] = float(np.mean([r["executed"] for r in sel]))
            cells[f"{s}->{t}"] = c
    results = {"object": obj.name, "checkpoint": str(ckpt), "hands": hands, "test_grasps": len(test),
               "matrix": cells, "grasps": rows, "seconds": time.time() - t0, "config": asdict(conf)}
    results["headline"] = cells.get("human->fetch")
    (folder / "transfer.json").write_text(json.dumps(results, indent=2))
    picks = [k for k in range(len(test)) if hands[ht[k]] == "human"][:3] or list(range(min(3, len(test))))
    try:
        from ngmodel.report_figures import transfer_figure

        results["figure"] = str(transfer_figure(folder / "fig" / "transfer.png", obj, test, train, dz, picks,
                                                "fetch" if "fetch" in hands else hands[0]))
    except Exception as e:  # a figure must not lose the numbers
        log.warning("transfer figure failed: %s", e)
    from ngmodel.report import refresh_index, transfer_latex, transfer_markdown

    (folder / "transfer.md").write_text(transfer_markdown(results))
    (folder / "transfer.tex").write_text(transfer_latex(results))
    refresh_index(folder)
    return results


def _parse_source(source: str, obj) -> tuple[str, int]:
    if ":" not in source:
        raise NgModelError(f"source={source!r}: use HAND:INDEX, e.g. human:3")
    h, i = source.split(":", 1)
    hd = obj.hand(h)  # UnknownNameError names the hands
    try:
        i = int(i)
    except ValueError:
        raise NgModelError(f"source={source!r}: INDEX must be an integer") from None
    if not 0 <= i < len(hd):
        raise NgModelError(f"source={source!r}: {h} has grasps 0..{len(hd) - 1}")
    return h, i


def load_object_pose(path: str) -> np.ndarray:
    """The rigid 4 x 4 ``T_frame_object`` in ``path`` (.npy, or text with 16 numbers)."""
    file = Path(path)
    if not file.is_file():
        raise NgModelError(f"object_pose={path}: no such file")
    try:
        T = np.load(file) if file.suffix == ".npy" else np.loadtxt(file)
        T = np.asarray(T, float).reshape(4, 4)
    except ValueError as e:
        raise NgModelError(f"object_pose={path}: expected a 4 x 4 matrix ({e})") from None
    R = T[:3, :3]
    if not (np.isfinite(T).all() and np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(R @ R.T, np.eye(3), atol=1e-4)
            and np.linalg.det(R) > 0):
        raise NgModelError(f"object_pose={path}: not a rigid transform (rotation and translation in metres, "
                           "last row 0 0 0 1)")
    return T


def to_object_frame(points_f: np.ndarray, normals_f: np.ndarray, T_frame_object: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) and normals (N, 3) given in a frame where the object sits at ``T_frame_object``,
    in the object frame."""
    R, t = T_frame_object[:3, :3], T_frame_object[:3, 3]
    return (points_f - t) @ R, normals_f @ R


def mesh_query_cloud(hand_mesh, object_mesh, T_frame_object: np.ndarray, n: int, seed: int = 0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A labelled cloud of a grasp from a posed hand mesh (in the frame where the object sits at
    ``T_frame_object``) and the object's own mesh (object frame): ``n`` area-weighted surface points
    of each with their outward normals, all in the object frame (metres); labels 0 object, 1 hand.
    Returns points (2n, 3), normals (2n, 3), labels (2n,)."""
    import trimesh

    hp, hf = trimesh.sample.sample_surface(hand_mesh, n, seed=seed)
    op, of = trimesh.sample.sample_surface(object_mesh, n, seed=seed + 1)
    hp, hn = to_object_frame(np.asarray(hp), np.asarray(hand_mesh.face_normals)[hf], T_frame_object)
    return (np.concatenate([op, hp]), np.concatenate([np.asarray(object_mesh.face_normals)[of], hn]),
            np.concatenate([np.zeros(n, int), np.ones(n, int)]))


def read_query_cloud(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The labelled cloud of a transfer query (``cloud=PATH``, an .npz): points (N, 3) and normals (N, 3),
    finite, the normals of unit length, and labels (N,) whole numbers, 0 object and > 0 hand, at least one
    hand point. Anything else is refused naming the file and what is wrong."""
    what = f"cloud={path}"
    if not Path(path).is_file():
        raise NgModelError(f"{what}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise NgModelError(f"{what}: not a NumPy .npz file ({_first_line(e)}); expected arrays points (N, 3), "
                           "normals (N, 3), labels (N,)") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise NgModelError(f"{what}: a single array, not an .npz; save it with "
                           "np.savez(FILE, points=points, normals=normals, labels=labels)")
    for key in ("points", "normals", "labels"):
        if key not in data:
            raise NgModelError(f"{what}: missing array {key!r} (need points, normals, labels; it has "
                               f"{', '.join(data.files) or 'no arrays'})")
    try:
        pts, nrm, lab = (np.asarray(data[k]) for k in ("points", "normals", "labels"))
    except (ValueError, OSError, EOFError) as e:
        raise NgModelError(f"{what}: an array cannot be read ({_first_line(e)})") from None
    for key, a in (("points", pts), ("normals", nrm), ("labels", lab)):
        if a.dtype.kind not in "biuf":
            raise NgModelError(f"{what}: {key} holds {a.dtype} values, not numbers")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise NgModelError(f"{what}: points has shape {pts.shape}; expected (N, 3), metres")
    n = len(pts)
    if n < 10:
        raise NgModelError(f"{what}: {n} points; at least 10 are needed to infer a latent code")
    if nrm.shape != pts.shape:
        raise NgModelError(f"{what}: normals has shape {nrm.shape}; expected {pts.shape}, one per point")
    if lab.shape != (n,):
        raise NgModelError(f"{what}: labels has shape {lab.shape}; expected ({n},), one per point")
    pts, nrm, lab = pts.astype(float), nrm.astype(float), lab.astype(float)
    for key, a in (("points", pts), ("normals", nrm), ("labels", lab)):
        bad = ~np.isfinite(a).reshape(n, -1).all(axis=1)
        if bad.any():
            raise NgModelError(f"{what}: {key} of {int(bad.sum())} of the {n} points are not finite (NaN or "
                               f"infinite; the first: point {int(np.flatnonzero(bad)[0])})")
    length = np.linalg.norm(nrm, axis=1)
    off = np.abs(length - 1.0) > NORMAL_TOLERANCE
    if off.any():
        raise NgModelError(f"{what}: {int(off.sum())} of the {n} normals are not of unit length (lengths "
                           f"{length.min():.3g} to {length.max():.3g}); normalise them")
    if (lab != np.round(lab)).any() or (lab < 0).any():
        bad = lab[(lab != np.round(lab)) | (lab < 0)]
        raise NgModelError(f"{what}: labels must be whole numbers, 0 for the object and > 0 for the hand "
                           f"({len(bad)} of the {n} are not, e.g. {bad[0]:g})")
    if not (lab > 0).any():
        raise NgModelError(f"{what}: no hand point (label > 0): a query is a grasp, the hand's surface and the "
                           "object's (label 0)")
    return pts, nrm, lab.astype(np.int64)


#: How far a query normal's length may be from 1.
NORMAL_TOLERANCE = 0.05


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:160]


def _query_cloud(conf: TransferConf, obj, T: np.ndarray, cloud=None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, dict | None]:
    """The query's labelled cloud in the object frame (metres), what it was made from, and how to draw
    it (None: a cloud is not drawn). ``T``: the object's pose in the query's frame; ``cloud``: the cloud
    file's arrays (:func:`read_query_cloud`), read here where not given."""
    if conf.hand_mesh:
        import trimesh

        file = Path(conf.hand_mesh)
        if not file.is_file():
            raise NgModelError(f"hand_mesh={conf.hand_mesh}: no such file")
        try:
            mesh = trimesh.load(file, force="mesh")
        except Exception as e:  # trimesh raises ValueError, KeyError ... for what it cannot read
            raise NgModelError(f"hand_mesh={conf.hand_mesh}: not a mesh file trimesh can read ({e})") from None
        if len(getattr(mesh, "faces", ())) == 0:
            raise NgModelError(f"hand_mesh={conf.hand_mesh}: no triangles in the file")
        pts, nrm, lab = mesh_query_cloud(mesh, obj.load_object().mesh, T, conf.query_points, conf.seed)
        hand_o = mesh.copy().apply_transform(np.linalg.inv(T))  # the hand in the object frame, to draw
        return pts, nrm, lab, f"hand mesh {conf.hand_mesh}", {"mesh": hand_o, "label": "query: hand mesh"}
    pts, nrm, lab = cloud if cloud is not None else read_query_cloud(conf.cloud)
    pts, nrm = to_object_frame(pts, nrm, T)
    return pts, nrm, lab, f"cloud {conf.cloud}", None


def transfer_query(conf: TransferConf) -> dict:
    """Rank the target hand's training grasps for one demonstration: a store grasp (``source``), a
    labelled cloud (``cloud``) or a posed hand mesh (``hand_mesh``), the last two in the object frame
    or with the object's pose in their frame (``object_pose``)."""
    conf.check()
    T_query = load_object_pose(conf.object_pose) if conf.object_pose else np.eye(4)
    cloud = read_query_cloud(conf.cloud) if conf.cloud else None  # a bad file refused before the model loads
    ckpt, module, ds, obj, train, hands, folder = _setup(conf.checkpoint, conf.dataset, conf.out)
    if conf.target not in hands:
        raise NgModelError(f"target={conf.target!r}: the model was trained on hands {', '.join(hands)}")
    if conf.cloud or conf.hand_mesh:
        pts_m, nrm, lab, label, view = _query_cloud(conf, obj, T_query, cloud)
        what = "hand_mesh" if conf.hand_mesh else "cloud"
        pts = obj.to_normalised(pts_m)
        if np.abs(pts).max() > 1.5:
            raise NgModelError(f"{what}={getattr(conf, what)}: points reach {np.abs(pts).max():.1f} normalised units "
                               "from the object's centre; expected metres, in the object frame or with "
                               "object_pose=FILE")
        x, v = sdf_samples_from_cloud(torch.as_tensor(pts, dtype=torch.float32),
                                      torch.as_tensor(nrm, dtype=torch.float32), torch.as_tensor(lab))
        z, _ = infer_latents(module, x[None], v[None], conf.infer, balanced=False)
    else:
        h, i = _parse_source(conf.source, obj)
        xyz, val = obj.hand(h).sdf(i)
        z, _ = infer_latents(module, torch.from_numpy(xyz)[None], torch.from_numpy(val)[None], conf.infer)
        label = f"{h} grasp {i}"
        view = {"hand": h, "T_base": obj.hand(h).array("T_base", i), "q": obj.hand(h).array("q", i),
                "label": f"query: {h}/{i}"}
    t = hands.index(conf.target)
    tdata = obj.hand(conf.target)
    cand = _candidates(train, t, tdata, conf.held_only)
    d = l1_distances(z.numpy(), module.codes.weight.detach().float().numpy()[cand])[0]
    order = np.argsort(d, kind="stable")[:conf.top]
    ranked = []
    for rank, k in enumerate(order):
        i = int(train.index[cand[k]])
        ranked.append({"rank": rank + 1, "index": i, "latent_l1": float(d[k]),
                       "T_base": tdata.array("T_base", i).tolist(), "q": tdata.array("q", i).tolist(),
                       "joint_names": tdata.joint_names, "sim_success": bool(tdata.array("sim_success", i))})
    out = {"query": label, "target": conf.target, "ranked": ranked}
    tag = (conf.source or Path(conf.cloud or conf.hand_mesh).stem).replace(":", "_")
    (folder / f"transfer_{tag}_{conf.target}.json").write_text(json.dumps(out, indent=2))
    try:
        from ngmodel.report_figures import query_figure

        out["figure"] = str(query_figure(folder / "fig" / f"transfer_{tag}_{conf.target}.png", obj, conf, ranked,
                                         view))
    except Exception as e:
        log.warning("query figure failed: %s", e)
    return out


def observed_object(mesh, conf: PoseRunConf):
    """The object the camera sees and the gripper picks: the model's mesh itself, or (with
    ``object_scale_sigma`` or ``object_bump_m``) one seeded instance that differs from it
    (:func:`ngdata.sensor.perturb_mesh`). Returns (mesh, what differs)."""
    if conf.object_scale_sigma == 0 and conf.object_bump_m == 0:
        return mesh, {"scale": 1.0, "bump_m": 0.0}
    from ngdata.sensor import perturb_mesh

    return perturb_mesh(mesh, conf.object_scale_sigma, conf.object_bump_m, conf.object_bump_wavelength_m,
                        np.random.default_rng([conf.seed, 77]))


def _scene_poses(mesh, conf: PoseRunConf, rng: np.random.Generator, graspable=None) -> list[np.ndarray]:
    """``conf.poses`` table-top poses: a resting pose (of the ``conf.stable_poses`` most probable,
    those passing ``graspable(T_world_object)`` if given), a random yaw and a random position."""
    stable = stable_poses(mesh, n=conf.stable_poses, seed=conf.seed)
    if graspable is not None:
        stable = [T for T in stable if graspable(place_on_table(mesh, T, 0.0))]
        if not stable:
            raise NgModelError(f"none of the object's {conf.stable_poses} most stable resting poses leaves a held "
                               f"{conf.grasp_hand} training grasp clear of the table; raise stable_poses or set "
                               "graspable_poses=false")
    out = []
    tilt_rng = np.random.default_rng([conf.seed, 9])  # apart from the scene draws: rest_tilt_deg=0 leaves the scenes as they were
    for _ in range(conf.poses):
        T0 = stable[int(rng.integers(len(stable)))]
        if conf.rest_tilt_deg > 0:
            T0 = tilted(T0, tilt_rng.uniform(0, 2 * np.pi), np.radians(conf.rest_tilt_deg))
        yaw = rng.uniform(0, 2 * np.pi)
        out.append(place_on_table(mesh, T0, yaw, rng.uniform(-conf.xy_range_m, conf.xy_range_m, 2)))
    return out


def tilted(T: np.ndarray, azimuth_rad: float, angle_rad: float) -> np.ndarray:
    """``T`` turned by ``angle_rad`` about the horizontal axis at ``azimuth_rad`` (world frame)."""
    from scipy.spatial.transform import Rotation

    axis = np.array([np.cos(azimuth_rad), np.sin(azimuth_rad), 0.0])
    out = np.array(T, float)
    out[:3, :3] = Rotation.from_rotvec(angle_rad * axis).as_matrix() @ out[:3, :3]
    return out


def hand_height_m(hand, T_world_base: np.ndarray, q: np.ndarray) -> float:
    """Height (m) of the posed hand's lowest surface point above the table (world z = 0)."""
    return float(hand.pose(T_world_base, q).points[0][:, 2].min())


def choose_grasp(hand, T_base: np.ndarray, q: np.ndarray, ok: np.ndarray, T_world_object: np.ndarray,
                 home_m: np.ndarray, clearance_m: float) -> int | None:
    """Index of the grasp whose palm is nearest to ``home_m`` under ``T_world_object``, among those
    marked ``ok`` whose hand stays ``clearance_m`` above the table; None if there is none."""
    best, best_d = None, np.inf
    for g in np.flatnonzero(ok):
        T = T_world_object @ T_base[g]
        if hand_height_m(hand, T, q[g]) < clearance_m:
            continue
        d = float(np.linalg.norm((T @ hand.T_base_palm)[:3, 3] - home_m))
        if d < best_d:
            best, best_d = int(g), d
    return best


def reachable_hypothesis(kept: list, fallbacks: list, choose, settle=None) -> tuple[list, int, int | None, int]:
    """(hypotheses, index used, grasp or None, how many hypotheses are kept ones): :func:`first_reachable`
    over the ``kept`` poses, and only where none of them leaves a grasp, over the ``fallbacks``
    (appended to the hypotheses, so an index >= the kept count is a fallback).
    ``settle(poses, stream)``: the estimator's finishing steps (snap, table, refit), run on each list
    as it is needed (stream 3 for the kept, 4 for the fallbacks: their own random streams)."""
    settle = settle or (lambda poses, stream: poses)
    hyps = settle(list(kept), 3)
    h, g = first_reachable(hyps, choose)
    if g is None and fallbacks:
        extra = settle(list(fallbacks), 4)
        h2, g = first_reachable(extra, choose)
        h = len(hyps) + h2 if g is not None else h
        return hyps + extra, h, g, len(hyps)
    return hyps, h, g, len(hyps)


def first_reachable(hypotheses: list, choose) -> tuple[int, int | None]:
    """(hypothesis index, grasp) of the first pose hypothesis for which ``choose(T_world_object)``
    finds a grasp; (0, None) when none does. The hypotheses come best first, so a twin is used
    only when the best estimate leaves no reachable grasp."""
    for h, T in enumerate(hypotheses):
        g = choose(T)
        if g is not None:
            return h, g
    return 0, None


@dataclass
class _PoseContext:
    """What every pose estimate of one object needs: the grasp hand's held training grasps and their
    contact maps and codes, and the object's shape (metres, object frame)."""

    om: object  # the watertight object (ngdata.objects.Object)
    hand: object
    T_base: np.ndarray  # (G, 4, 4) the grasp hand's training grasps
    q: np.ndarray  # (G, dof)
    ok: np.ndarray  # (G,) held in the store's physics check
    phi: np.ndarray  # (G, P) contact maps
    rows: np.ndarray  # (G,) their rows of the training table
    store_idx: np.ndarray  # (G,) their indices in the store
    codes: torch.Tensor  # (rows, latent) every training code
    points_m: np.ndarray  # (P, 3) the object's contact-map points
    centre: np.ndarray
    radius: float
    axes: np.ndarray  # (3, 3) principal axes (rows)
    home: np.ndarray
    clearance_m: float
    z_any: torch.Tensor  # the code whose object SDF the baseline fits
    rest_rotations: np.ndarray | None  # (K, 3, 3) the object's resting orientations (object to world);
    # only with snap_to_rest or pose.init=rest

    def choose(self, T_world_object: np.ndarray) -> int | None:
        """The grasp (row) :func:`choose_grasp` picks under this object pose, or None."""
        return choose_grasp(self.hand, self.T_base, self.q, self.ok, T_world_object, self.home, self.clearance_m)


def _pose_context(conf: PoseRunConf, module, obj, train, hands, rng: np.random.Generator) -> _PoseContext:
    from ngdata.hands import load_hand

    if conf.grasp_hand not in hands:
        raise NgModelError(f"grasp_hand={conf.grasp_hand!r}: the model was trained on hands {', '.join(hands)}")
    if conf.pose.code not in ("typical", "random"):
        raise NgModelError(f"pose.code={conf.pose.code!r}: expected 'typical' or 'random'")
    om = obj.load_object()
    mesh = om.mesh
    hd = obj.hand(conf.grasp_hand)
    rows = np.flatnonzero(train.hand.numpy() == hands.index(conf.grasp_hand))  # rows of the training table
    store_idx = train.index.numpy()[rows]
    codes = module.codes.weight.detach().float()
    points_m = obj.to_metres(obj.points)
    z_any = codes[int(rng.integers(len(codes)))]  # "an arbitrary training grasp" (the object SDF is shared)
    if conf.pose.code == "typical":
        probe = points_m + np.random.default_rng([conf.seed, 7]).normal(0.0, 0.01, points_m.shape)  # near the surface
        z_any = codes[typical_code(module, codes, probe, obj.offset_m, obj.scale_m, conf.pose.bf16)]
    return _PoseContext(om=om, hand=load_hand(conf.grasp_hand), T_base=hd.array("T_base")[store_idx],
                        q=hd.array("q")[store_idx], ok=hd.array("sim_success")[store_idx].astype(bool),
                        phi=train.contact.numpy()[rows], rows=rows, store_idx=store_idx, codes=codes,
                        points_m=points_m, centre=0.5 * (mesh.bounds[0] + mesh.bounds[1]),
                        radius=float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]) / 2),
                        axes=np.asarray(mesh.principal_inertia_vectors, float),
                        home=np.asarray(conf.home_m, float), clearance_m=conf.clearance_m, z_any=z_any,
                        rest_rotations=(stable_poses(mesh, n=conf.rest_poses, seed=conf.seed)[:, :3, :3]
                                        if conf.snap_to_rest or conf.pose.init in ("rest", "auto") else None))


@dataclass
class _Estimate:
    """What :func:`_estimate` found for one observed cloud."""

    base: PoseEstimate  # the baseline; its T_world_object is the hypothesis used
    hyps: list  # the settled poses tried: the kept hypotheses, then (where needed) the fallbacks
    kept: int  # how many of hyps are kept ones
    h: int  # the hypothesis used (0 where none leaves a grasp)
    g: int | None  # the grasp (row of the context) or None
    objective: float  # the objective of the hypothesis used (as fitted, before the finishing steps)
    refined: PoseEstimate | None = None  # with contact
    matched: np.ndarray | None = None  # (L, 3) the observed points matched to the grasp's contacts
    seconds: dict = field(default_factory=dict)  # {"baseline", "contact"}

    @property
    def fallback(self) -> bool:
        return self.h >= self.kept

    def record(self) -> dict:
        """The fields a trial row and a query share."""
        best = self.base.objective
        return {"baseline_objective": best, "accepted": bool(self.base.accepted), "hypotheses": len(self.hyps),
                "kept": self.kept, "hypothesis": self.h, "fallback": self.fallback,
                "hypothesis_objective": self.objective,
                "objective_ratio": self.objective / best if best > 0 else float("nan")}


def _estimate(ctx: _PoseContext, module, obj, points_w: np.ndarray, eye_m, conf: PoseRunConf,
              key: list[int]) -> _Estimate:
    """Baseline pose, the grasp it leaves reachable, and the pose refined with that grasp's contact.
    The hypotheses tried are the kept ones (``baseline.alternatives``), then, where none of those
    leaves a reachable grasp and ``conf.twin_fallback``, the fallbacks within
    ``conf.twin_fallback_max_ratio`` x the best objective. ``eye_m``: the camera's position (world,
    metres) or None; ``key`` seeds the random steps."""
    t0 = time.time()
    view_dir = None if eye_m is None else points_w.mean(0) - eye_m
    scene = Scene(ctx.points_m, table_z_m=0.0, eye_m=eye_m)
    base = estimate_baseline(module, ctx.z_any, points_w, obj.offset_m, obj.scale_m, ctx.centre, ctx.radius,
                             conf.pose, np.random.default_rng([*key, 1]), view_dir=view_dir, axes_o=ctx.axes,
                             scene=scene, rest_rotations=ctx.rest_rotations)

    def settle(poses: list, stream: int) -> list:  # the estimator's finishing steps, per hypothesis
        if conf.snap_to_rest:
            poses = [snap_to_rest(T, ctx.rest_rotations, ctx.centre) for T in poses]
        if conf.rest_on_table:
            poses = [rest_on_table(T, ctx.points_m) for T in poses]
        if conf.snap_to_rest and conf.snap_refit:  # the object term again (no contacts), along the table only
            along = replace(conf.pose, contact_planar=True)
            poses = [refine_with_contact(module, ctx.z_any, points_w, np.zeros((0, 3)),
                                         PoseEstimate(T, 0.0, 1, True), obj.offset_m, obj.scale_m, ctx.radius,
                                         along, np.random.default_rng([*key, stream]), scene=scene).T_world_object
                     for T in poses]
            if conf.rest_on_table:
                poses = [rest_on_table(T, ctx.points_m) for T in poses]
        return poses

    kept = base.alternatives or [(base.T_world_object, base.objective)]
    fallbacks = [(T, f) for T, f in base.fallbacks
                 if conf.twin_fallback and f <= conf.twin_fallback_max_ratio * base.objective]
    hyps, h, g, n_kept = reachable_hypothesis([T for T, _ in kept], [T for T, _ in fallbacks], ctx.choose, settle)
    base.T_world_object = hyps[h]
    est = _Estimate(base, hyps, n_kept, h, g, [f for _, f in kept + fallbacks][h],
                    seconds={"baseline": time.time() - t0, "contact": 0.0})
    if g is None:
        return est
    t1 = time.time()
    contacts = contact_points_world(ctx.phi[g], ctx.points_m, base.T_world_object, conf.pose)
    est.matched = match_contacts(contacts, points_w, conf.pose.contact_match_m)
    refined = refine_with_contact(module, ctx.codes[ctx.rows[g]], points_w, est.matched, base, obj.offset_m,
                                  obj.scale_m, ctx.radius, conf.pose, np.random.default_rng([*key, 2]), scene=scene)
    if conf.snap_to_rest:
        refined.T_world_object = snap_to_rest(refined.T_world_object, ctx.rest_rotations, ctx.centre)
    if conf.rest_on_table:
        refined.T_world_object = rest_on_table(refined.T_world_object, ctx.points_m)
    est.refined = refined
    est.seconds["contact"] = time.time() - t1
    return est


def pose_query(conf: PoseRunConf) -> dict:
    """The pose of one observed cloud (``conf.cloud``): baseline and with contact, and the grasp the
    with-contact pose leaves to execute (``T_world_base`` and joint values); ``pose_<name>.json``."""
    file = Path(conf.cloud)
    if not file.is_file():
        raise NgModelError(f"cloud={conf.cloud}: no such file")
    try:
        data = np.load(file, allow_pickle=False)
    except (ValueError, OSError) as e:
        raise NgModelError(f"cloud={conf.cloud}: not a NumPy .npz file ({e}); expected 'points' (N, 3) and "
                           "optionally 'eye' (3,), metres in the table's frame") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise NgModelError(f"cloud={conf.cloud}: a single array, not an .npz; save it with "
                           "np.savez(FILE, points=points, eye=eye)")
    if "points" not in data:
        raise NgModelError(f"cloud={conf.cloud}: missing array 'points' (N, 3), metres in the table's frame "
                           f"(it has {', '.join(data.files) or 'no arrays'})")
    points = np.asarray(data["points"])
    if points.dtype.kind not in "biuf" or points.ndim != 2 or points.shape[1] != 3:
        raise NgModelError(f"cloud={conf.cloud}: points of shape {points.shape} ({points.dtype}); expected (N, 3) "
                           "numbers, metres in the table's frame")
    if not np.isfinite(points).all():
        raise NgModelError(f"cloud={conf.cloud}: {int((~np.isfinite(points)).any(axis=1).sum())} of its "
                           f"{len(points)} points are not finite (NaN or infinite)")
    ckpt, module, ds, obj, train, hands, folder = _setup(conf.checkpoint, conf.dataset, conf.out)
    ctx = _pose_context(conf, module, obj, train, hands, np.random.default_rng(conf.seed))
    points_w = check_cloud(points.astype(float), ctx.radius)
    low = float(points_w[:, 2].min())
    if not -0.02 <= low <= 2 * ctx.radius:
        raise NgModelError(f"cloud={conf.cloud}: its lowest point is at z = {low:.3f} m, but the object rests on the "
                           "table at z = 0: is the cloud in the table's frame (metres, z up)?")
    eye = None
    if "eye" in data:
        eye = np.asarray(data["eye"], float).reshape(-1)
        if eye.shape != (3,) or not np.isfinite(eye).all():
            raise NgModelError(f"cloud={conf.cloud}: 'eye' must be the camera position, 3 numbers in metres")
        if eye[2] <= 0 or np.linalg.norm(eye - points_w.mean(0)) <= ctx.radius:
            raise NgModelError(f"cloud={conf.cloud}: 'eye' {eye.tolist()} is below the table or inside the object; "
                               "it is the camera's position in the table's frame (metres)")
    est = _estimate(ctx, module, obj, points_w, eye, conf, [conf.seed, 0])
    base, g = est.base, est.g
    out = {"query": str(file), "object": obj.name, "checkpoint": str(ckpt), "points": len(points_w),
           "T_baseline": base.T_world_object.tolist(), **est.record(), "grasp_hand": conf.grasp_hand,
           "grasp": None, "estimator": conf.estimator, "config": asdict(conf)}
    if not base.accepted:
        log.warning("%s: the best fit's objective %.4f is above pose.threshold %.4f; the pose may be wrong",
                    file, base.objective, conf.pose.threshold)
    if g is None:
        log.warning("%s: no %s grasp clears the table under any pose hypothesis", file, conf.grasp_hand)
    else:
        if est.fallback:
            log.warning("%s: executing a fallback twin (objective %.1f x the best's): no better-fitting pose "
                        "leaves a reachable grasp", file, est.objective / max(base.objective, 1e-12))
        T_est = est.refined.T_world_object
        T_grasp = T_est @ ctx.T_base[g]
        clear = hand_height_m(ctx.hand, T_grasp, ctx.q[g])
        out.update(T_contact=T_est.tolist(), contact_points=len(est.matched), contact_kept=est.refined.contact_kept,
                   grasp=int(ctx.store_idx[g]), T_world_base=T_grasp.tolist(), q=ctx.q[g].tolist(),
                   joint_names=obj.hand(conf.grasp_hand).joint_names, table_clearance_m=clear,
                   contact_grasp_clear=clear >= conf.clearance_m)
        if clear < conf.clearance_m:
            log.warning("%s: under the with-contact pose the grasp's hand comes %.1f mm from the table "
                        "(clearance_m %.1f mm)", file, 1e3 * clear, 1e3 * conf.clearance_m)
    out["seconds"] = est.seconds
    path = folder / f"pose_{file.stem}.json"
    path.write_text(json.dumps(out, indent=2))
    out["file"] = str(path)
    return out


def run_pose(conf: PoseRunConf) -> dict:
    """Pose estimation (baseline, with contact) and the pick test on seeded table-top scenes; with
    ``conf.cloud``, the pose of that one cloud (:func:`pose_query`)."""
    from tqdm import tqdm

    from ngdata.physics import object_mass
    from ngdata.views import render_partial

    conf.check()
    if conf.cloud:
        return pose_query(conf)
    t_start = time.time()
    ckpt, module, ds, obj, train, hands, folder = _setup(conf.checkpoint, conf.dataset, conf.out)
    rng = np.random.default_rng(conf.seed)
    ctx = _pose_context(conf, module, obj, train, hands, rng)
    mesh = ctx.om.mesh
    T_base, q, points_m = ctx.T_base, ctx.q, ctx.points_m
    trials, drawn = [], []  # drawn: per trial (k, observed cloud, T_true, T_baseline, T_contact or None)
    # table clearance does not depend on yaw or position: one check per resting pose
    graspable = (lambda T: ctx.choose(T) is not None) if conf.graspable_poses else None
    real, real_info = observed_object(mesh, conf)
    sensor = None
    if conf.observation != "clean":
        from ngdata.sensor import sensor_model

        sensor = sensor_model(conf.observation)
    sim = pick_simulator(real, object_mass(ctx.om), ctx.hand, conf.pick)
    try:
        for k, T_true in enumerate(tqdm(_scene_poses(mesh, conf, rng, graspable), desc="pose", disable=None)):
            if conf.rest_by_drop:  # let go tilted, above the table: where it settles is the truth
                from ngdata.mujoco_sim import settle_on_table

                drop_rng = np.random.default_rng([conf.seed, k, 5])
                T_true = tilted(T_true, drop_rng.uniform(0, 2 * np.pi), np.radians(drop_rng.uniform(0, conf.drop_tilt_deg)))
            if real is not mesh or conf.rest_by_drop:  # the real object's lowest point onto the table
                T_true = T_true.copy()
                T_true[2, 3] -= float((np.asarray(real.vertices) @ T_true[:3, :3].T + T_true[:3, 3])[:, 2].min())
            if conf.rest_by_drop:
                T_true = settle_on_table(real, object_mass(ctx.om), T_true, conf.pick)
            cloud = render_partial(real, T_true, conf.camera_distance_m, conf.camera_elevation_deg, 0.0,
                                   conf.image_size, depth_noise_m=conf.depth_noise_m,
                                   rng=np.random.default_rng([conf.seed, k]), sensor=sensor)
            eye = -cloud.extrinsics[:3, :3].T @ cloud.extrinsics[:3, 3]  # camera position (world)
            est = _estimate(ctx, module, obj, cloud.points, eye, conf, [conf.seed, k])
            base, g, refined, matched = est.base, est.g, est.refined, est.matched
            region = contact_region(ctx.phi[g]) if g is not None else None  # where the executed grasp touches
            row = {"trial": k, "points": len(cloud.points), "baseline": pose_errors(base.T_world_object, T_true,
                                                                                      points_m, ctx.centre, region),
                   **est.record(), "baseline_runs": base.runs, "seconds_baseline": est.seconds["baseline"],
                   "T_true": T_true.tolist(), "T_baseline": base.T_world_object.tolist()}
            # the oracle: the same rule with a perfect pose (for a symmetric object the estimate may be
            # a symmetric twin of the truth, so the grasp is chosen again under the true pose)
            g_true = ctx.choose(T_true)
            if g_true is None:
                row["success_true_pose"], row["reason_true_pose"] = False, "no reachable grasp"
            else:
                r = sim.pick(T_true, T_true @ T_base[g_true], q[g_true])
                row["success_true_pose"], row["reason_true_pose"] = bool(r.success), r.reason
            if g is None:
                row.update(grasp=None, success_baseline=False, success_contact=False,
                           reason_baseline="no reachable grasp", reason_contact="no reachable grasp")
                trials.append(row)
                drawn.append((k, cloud.points, T_true, base.T_world_object, None))
                continue
            row.update(grasp=int(ctx.store_idx[g]), contact_points=len(matched), seconds_contact=est.seconds["contact"],
                       contact_kept=refined.contact_kept,
                       contact=pose_errors(refined.T_world_object, T_true, points_m, ctx.centre, region),
                       T_contact=refined.T_world_object.tolist())
            for key, T_est in (("baseline", base.T_world_object), ("contact", refined.T_world_object)):
                r = sim.pick(T_true, T_est @ T_base[g], q[g])
                row[f"success_{key}"], row[f"reason_{key}"] = bool(r.success), r.reason
            trials.append(row)
            drawn.append((k, cloud.points, T_true, base.T_world_object, refined.T_world_object))
    finally:
        sim.close()
    picked = figure_trials(trials, conf.figures)
    figs = [(*drawn[i], _outcome(trials[i])) for i in picked]
    results = {"object": obj.name, "checkpoint": str(ckpt), "trials": trials, "poses": conf.poses,
               "summary": summarise_pose(trials), "seconds": time.time() - t_start, "config": asdict(conf),
               "observed_object": real_info}
    (folder / "pose.json").write_text(json.dumps(results, indent=2))
    try:
        from ngmodel.report_figures import pose_figure

        results["figure"] = str(pose_figure(folder / "fig" / "pose.png", points_m, figs))
    except Exception as e:
        log.warning("pose figure failed: %s", e)
    from ngmodel.report import pose_latex, pose_markdown, refresh_index

    (folder / "pose.md").write_text(pose_markdown(results))
    (folder / "pose.tex").write_text(pose_latex(results))
    refresh_index(folder)
    return results


def figure_trials(trials: list[dict], n: int) -> list[int]:
    """Indices of the ``n`` trials to draw: failed picks first (with contact failed, then the baseline
    alone), each group in trial order, then held ones, so a figure shows what went wrong."""
    def rank(i):
        t = trials[i]
        return (bool(t["success_contact"]), bool(t["success_baseline"]), i)

    return sorted(sorted(range(len(trials)), key=rank)[:max(n, 0)])


def _outcome(trial: dict) -> str:
    """A figure title's pick outcome, e.g. "baseline held, with contact pushed off"."""
    b, c = trial["reason_baseline"], trial["reason_contact"]
    return f"{b}" if b == c == "no reachable grasp" else f"baseline {b}, with contact {c}"


REGION_OFF_MM = 10.0  # a pose this far off at the grasp's contact region (region_adds_mm) is "off there"


def failure_cause(trial: dict, key: str) -> str | None:
    """Why the pick through the ``key`` ("baseline" or "contact") pose failed, None where it held:
    ``no reachable grasp`` (no grasp clears the table under the estimate); ``fails at the true pose``
    (the oracle's pick failed too: the scene, not the pose); ``off at the contacts, turned`` / ``off at
    the contacts, slid`` (the contact region more than :data:`REGION_OFF_MM` from the true surface, the
    rotation error above / up to 90 degrees); ``near, but <reason>`` (the pose was close where the hand
    touches and the pick still failed: the simulator's reason)."""
    if trial.get(f"success_{key}"):
        return None
    if trial.get("grasp") is None:
        return "no reachable grasp"
    if not trial.get("success_true_pose"):
        return "fails at the true pose"
    err = trial.get(key) or {}
    off = err.get("region_adds_mm")
    if off is not None and off > REGION_OFF_MM:
        return "off at the contacts, turned" if err["rotation_deg"] > 90 else "off at the contacts, slid"
    return f"near, but {trial.get(f'reason_{key}', 'failed')}"


def summarise_pose(trials: list[dict]) -> dict:
    out = {"trials": len(trials), "with_grasp": sum(t["grasp"] is not None for t in trials)}
    for key in ("baseline", "contact"):
        errs = [t[key] for t in trials if key in t]
        if errs:
            a = {m: np.array([e[m] for e in errs if m in e]) for m in {m for e in errs for m in e}}
            out[key] = {"rotation_deg_median": float(np.median(a["rotation_deg"])),
                        "translation_mm_median": float(np.median(a["translation_mm"])),
                        "adds_mm_mean": float(a["adds_mm"].mean()), "adds_mm_median": float(np.median(a["adds_mm"])),
                        "adds_below_10mm": float((a["adds_mm"] < 10).mean()),
                        "adds_below_20mm": float((a["adds_mm"] < 20).mean())}
            for m in ("region_add_mm", "region_adds_mm"):  # at the executed grasp's contact region
                if len(a.get(m, ())):
                    out[key][f"{m}_median"] = float(np.median(a[m]))
    causes = {key: Counter(c for t in trials if (c := failure_cause(t, key)) is not None) for key in ("baseline", "contact")}
    out["failure_causes"] = {k: dict(sorted(v.items(), key=lambda kv: (-kv[1], kv[0]))) for k, v in causes.items() if v}
    reach = [t for t in trials if t["grasp"] is not None]
    # trials executed through a kept twin, and through a fallback twin (PoseRunConf.twin_fallback)
    out["twin_used"] = sum(t.get("hypothesis", 0) > 0 and not t.get("fallback", False) for t in trials)
    out["fallback_used"] = sum(bool(t.get("fallback", False)) and t["grasp"] is not None for t in trials)
    for key in ("baseline", "contact", "true_pose"):
        out[f"success_{key}"] = float(np.mean([t.get(f"success_{key}", False) for t in trials]))
        # among the trials where the estimate left a reachable grasp
        out[f"success_{key}_reachable"] = float(np.mean([t[f"success_{key}"] for t in reach])) if reach else float("nan")
    from ngmodel.metrics import mcnemar_exact

    # paired: baseline and with contact on the same scenes (each trial's one observed cloud)
    m = mcnemar_exact([t.get("success_baseline", False) for t in trials],
                      [t.get("success_contact", False) for t in trials]) if trials else None
    if m is not None:
        out["mcnemar"] = {"baseline_only": m["a_only"], "contact_only": m["b_only"], "p_value": m["p_value"]}
    secs = [t["seconds_baseline"] + t.get("seconds_contact", 0.0) for t in trials]
    out["seconds_per_trial"] = float(np.mean(secs))
    return out
