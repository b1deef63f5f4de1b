"""The dataset store: one Zarr v3 group per dataset (a folder, or a zip made by :func:`pack`).

Layout (every array's shape, dtype, unit and meaning: ``docs/dataset_format.md``)::

    /                       attrs: schema, schema_version, complete, provenance, config, ...
    README.md, preview.png  the dataset card (plain files next to the Zarr metadata)
    <object>/               attrs: offset_m, scale_m, alpha, source, hands, ...
        object_points, object_normals
        <hand>/             attrs: joint_names, link_names, provenance, licence, split sizes, stats
            T_base, q, epsilon_l1, ..., split, contact_map,
            sdf_xyz, sdf_value, cloud_points, cloud_normals, cloud_labels, cloud_camera,
            cloud_count, camera_extrinsics, camera_intrinsics, scene_done

Per-scene arrays are chunked one scene per chunk along their first axis, so concurrent workers on
different scenes never write the same chunk; ``scene_done[i]`` is written after scene ``i``'s
arrays, and the root's ``complete`` flag only after every scene is done and the card is written.

This module is the store's only reader and writer: :func:`open_dataset` (typed accessors),
:func:`validate`, :func:`pack`, :func:`info`.
"""

from __future__ import annotations

import hashlib
import logging
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ngdata.errors import NgDataError, UnknownNameError

log = logging.getLogger(__name__)

# The dataset card (README.md, preview.png) sits beside the Zarr metadata, and consolidated metadata
# is an extension of Zarr v3; both are intended here.
warnings.filterwarnings("ignore", message=r"Object at .* is not recognized as a component", category=UserWarning)
warnings.filterwarnings("ignore", message=r"Consolidated metadata is currently not part", category=UserWarning)

SCHEMA = "ngdata.dataset"
SCHEMA_VERSION = "1.0.0"
MANIFEST = "MANIFEST.sha256"
SPLITS = ("train", "test", "unused")

#: name -> (unit, frame, meaning) of every per-hand array; the first axis is the grasp (scene) axis G.
HAND_ARRAYS = {
    "T_base": ("m", "object", "hand base frame in the object frame, (G, 4, 4) float64"),
    "q": ("rad|m", "-", "joint values in the order of attrs joint_names, (G, dof) float64"),
    "grasp_id": ("1", "-", "index of the grasp in the sampler's selection, (G,) int32"),
    "epsilon_l1": ("1", "-", "Ferrari-Canny epsilon of the L1 grasp wrench space, (G,) float64"),
    "volume_l1": ("1", "-", "volume of the L1 grasp wrench space, (G,) float64"),
    "epsilon_linf": ("1", "-", "Ferrari-Canny epsilon of the L-infinity grasp wrench space, (G,) float64"),
    "sim_success": ("1", "-", "physics check (the store's physics.engine): object held under gravity from six directions, (G,) bool"),
    "sim_displacement_m": ("m", "object", "object displacement per gravity direction (NaN after the first drop), (G, 6) float32"),
    "split": ("1", "-", "0 train, 1 test, 2 unused, (G,) int8"),
    "contact_map": ("1", "-", "phi = exp(-d / alpha) at each object point, in [0, 1], (G, P) float32"),
    "sdf_xyz": ("normalised", "object", "SDF query points, first half inside a surface, (G, N, 3) float32"),
    "sdf_value": ("normalised", "-", "signed distance to the object and to the hand, (G, N, 2) float32"),
    "cloud_points": ("normalised", "object", "fused multi-view cloud, first cloud_count valid, (G, M, 3) float32"),
    "cloud_normals": ("1", "object", "unit normals of the cloud points, (G, M, 3) float32"),
    "cloud_labels": ("1", "-", "0 object, k >= 1 hand link attrs link_names[k - 1], -1 padding, (G, M) int16"),
    "cloud_camera": ("1", "-", "view that saw each point, -1 padding, (G, M) int16"),
    "cloud_count": ("1", "-", "valid points per cloud, (G,) int32"),
    "camera_extrinsics": ("m", "object", "world (object frame, metres) -> camera, OpenGL axes, (G, V, 4, 4) float32"),
    "camera_intrinsics": ("px", "-", "fx, fy, cx, cy of every view, (G, 4) float32"),
    "scene_done": ("1", "-", "scene written completely, (G,) bool"),
}
OBJECT_ARRAYS = {
    "object_points": ("normalised", "object", "fixed object surface point set of the contact maps, (P, 3) float32"),
    "object_normals": ("1", "object", "outward unit normals of object_points, (P, 3) float32"),
}


class StoreError(NgDataError):
    """A store that is missing, foreign, of another schema version, or inconsistent."""


def _open_root(path: str | Path, mode: str = "r"):
    import zarr

    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path}: no such dataset store")
    if path.is_file():
        if mode != "r":
            raise StoreError(f"{path}: a packed (zip) store is read-only")
        if not zipfile.is_zipfile(path):
            raise StoreError(f"{path}: not a zip file nor a store folder")
        store = zarr.storage.ZipStore(str(path), mode="r")
    else:
        store = zarr.storage.LocalStore(str(path), read_only=mode == "r")
    try:
        return zarr.open_group(store, mode=mode, zarr_format=3, use_consolidated=False)
    except Exception as exc:  # noqa: BLE001 - zarr raises several kinds for a non-store
        raise StoreError(f"{path}: not a Zarr v3 store ({type(exc).__name__}: {exc})") from exc


def check_schema(attrs: dict, path) -> None:
    """Refuse a foreign store or one of another major schema version, naming what was found."""
    if attrs.get("schema") != SCHEMA:
        raise StoreError(f"{path}: not an ngdata dataset (root attribute schema={attrs.get('schema')!r}, "
                         f"expected {SCHEMA!r})")
    found = str(attrs.get("schema_version", "?"))
    if found.split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        raise StoreError(f"{path}: schema version {found} cannot be read by this ngdata (reads "
                         f"{SCHEMA_VERSION.split('.')[0]}.x); rebuild the dataset or install a matching ngdata")


@dataclass
class Scene:
    """One grasp scene read from the store (normalised units unless a name says _m)."""

    object: str
    hand: str
    index: int
    split: str
    T_base: np.ndarray  # (4, 4) metres, object frame
    q: np.ndarray  # (dof,)
    contact_map: np.ndarray  # (P,)
    sdf_xyz: np.ndarray  # (N, 3)
    sdf_value: np.ndarray  # (N, 2) object, hand


class HandData:
    """The grasps of one hand on one object (typed accessors over the hand group)."""

    def __init__(self, group, object_name: str, hand: str):
        self.group, self.object, self.name = group, object_name, hand
        self.attrs = dict(group.attrs)

    def _arr(self, name: str):
        try:
            return self.group[name]
        except KeyError:
            raise StoreError(f"{self.object}/{self.name}: array {name!r} is missing") from None

    def __len__(self) -> int:
        return int(self._arr("split").shape[0])

    @property
    def joint_names(self) -> list[str]:
        return list(self.attrs["joint_names"])

    @property
    def link_names(self) -> list[str]:
        return list(self.attrs["link_names"])

    def array(self, name: str, index=slice(None)) -> np.ndarray:
        """Any per-hand array (see ``HAND_ARRAYS``), optionally one scene or a slice."""
        if name not in HAND_ARRAYS:
            raise UnknownNameError("hand array", name, list(HAND_ARRAYS))
        return np.asarray(self._arr(name)[index])

    def split_indices(self, split: str) -> np.ndarray:
        if split not in SPLITS:
            raise UnknownNameError("split", split, list(SPLITS))
        return np.flatnonzero(self.array("split") == SPLITS.index(split))

    @property
    def T_base(self) -> np.ndarray:
        return self.array("T_base")

    @property
    def q(self) -> np.ndarray:
        return self.array("q")

    @property
    def contact_maps(self) -> np.ndarray:
        return self.array("contact_map")

    def sdf(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) query points and (N, 2) object/hand SDF of scene ``i`` (normalised units)."""
        return self.array("sdf_xyz", i), self.array("sdf_value", i)

    def cloud(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Valid points (n, 3), normals (n, 3) and labels (n,) of scene ``i``'s fused cloud."""
        n = int(self.array("cloud_count", i))
        return (self.array("cloud_points", i)[:n], self.array("cloud_normals", i)[:n],
                self.array("cloud_labels", i)[:n])

    def scene(self, i: int) -> Scene:
        if not 0 <= i < len(self):
            raise StoreError(f"{self.object}/{self.name}: scene {i} out of range 0..{len(self) - 1}")
        xyz, val = self.sdf(i)
        return Scene(self.object, self.name, i, SPLITS[int(self.array("split", i))], self.array("T_base", i),
                     self.array("q", i), self.array("contact_map", i), xyz, val)


class ObjectData:
    """One object's group: its normalisation, its fixed point set and its hands."""

    def __init__(self, group, name: str):
        self.group, self.name = group, name
        self.attrs = dict(group.attrs)

    @property
    def hands(self) -> list[str]:
        return list(self.attrs.get("hands", []))

    @property
    def offset_m(self) -> np.ndarray:
        return np.asarray(self.attrs["offset_m"], float)

    @property
    def scale_m(self) -> float:
        return float(self.attrs["scale_m"])

    @property
    def normalisation(self) -> dict:
        """How offset_m and scale_m were chosen: ``rule`` ``object`` (from the object alone, data
        version 16 on) or ``scene`` (stores before it also took the hands' points into the scale)."""
        return dict(self.attrs.get("normalisation") or {"rule": "scene", "recorded": False})

    def to_metres(self, points_normalised: np.ndarray) -> np.ndarray:
        return np.asarray(points_normalised) * self.scale_m + self.offset_m

    def to_normalised(self, points_m: np.ndarray) -> np.ndarray:
        return (np.asarray(points_m) - self.offset_m) / self.scale_m

    def load_object(self):
        """The watertight object these scenes were built from (:func:`ngdata.objects.load_object`
        on the recorded source: a YCB name or a mesh path)."""
        from ngdata.objects import load_object

        src = self.attrs.get("source", self.name)
        return load_object(src.split(":", 1)[1] if src.startswith("ycb:") else src, unit=self.attrs.get("unit"))

    @property
    def points(self) -> np.ndarray:
        return np.asarray(self.group["object_points"][...])

    @property
    def normals(self) -> np.ndarray:
        return np.asarray(self.group["object_normals"][...])

    def hand(self, name: str) -> HandData:
        if name not in self.hands:
            raise UnknownNameError(f"hand in {self.name}", name, self.hands)
        return HandData(self.group[name], self.name, name)


class Dataset:
    """An opened store. ``ds.objects``, ``ds.object(name)``, ``ds.scenes(object, split)``."""

    def __init__(self, root, path):
        self.root, self.path = root, Path(path)
        self.attrs = dict(root.attrs)

    @property
    def objects(self) -> list[str]:
        return list(self.attrs.get("objects", []))

    @property
    def complete(self) -> bool:
        return bool(self.attrs.get("complete", False))

    def object(self, name: str) -> ObjectData:
        if name not in self.objects:
            raise UnknownNameError(f"object in {self.path}", name, self.objects)
        return ObjectData(self.root[name], name)

    def scenes(self, object_name: str, split: str = "train", hands: list[str] | None = None) -> list[tuple[str, int]]:
        """(hand, index) of every scene of ``object_name`` in ``split``, hands in store order."""
        obj = self.object(object_name)
        out = []
        for h in hands or obj.hands:
            out += [(h, int(i)) for i in obj.hand(h).split_indices(split)]
        return out

    def card(self) -> str:
        """The dataset card (README.md inside the store), or '' when absent."""
        try:
            return _read_file(self.path, "README.md").decode()
        except (FileNotFoundError, KeyError):
            return ""


def _read_file(path: Path, name: str) -> bytes:
    if path.is_file():
        with zipfile.ZipFile(path) as z:
            return z.read(name)
    return (path / name).read_bytes()


def open_dataset(path: str | Path, allow_incomplete: bool = False) -> Dataset:
    """Open a store folder or packed zip, checking its schema (and that the build finished)."""
    root = _open_root(path)
    attrs = dict(root.attrs)
    check_schema(attrs, path)
    if not attrs.get("complete") and not allow_incomplete:
        raise StoreError(f"{path}: the build of this store did not finish (root attribute complete=false); "
                         "run the same `ngdata build` again to resume it")
    return Dataset(root, path)


# --------------------------------------------------------------------------------------------- validate
def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _check_manifest(path: Path) -> list[str]:
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        if MANIFEST not in names:
            return [f"{path}: {MANIFEST} is missing from the packed store"]
        problems = []
        listed = {}
        for line in z.read(MANIFEST).decode().splitlines():
            digest, _, name = line.partition("  ")
            listed[name] = digest
        for name, digest in listed.items():
            if name not in names:
                problems.append(f"{name}: listed in {MANIFEST} but missing from the zip")
            elif _sha256(z.read(name)) != digest:
                problems.append(f"{name}: SHA-256 differs from {MANIFEST}")
        extra = sorted(names - set(listed) - {MANIFEST})
        if extra:
            problems.append(f"{extra[0]}: in the zip but not in {MANIFEST}")
        return problems


def validate(path: str | Path, mesh_check: bool = True, mesh_samples: int = 512) -> list[str]:
    """Every broken invariant of a store, as messages naming the array (empty list: valid)."""
    path = Path(path)
    problems: list[str] = []
    if path.is_file():
        problems += _check_manifest(path)
        if problems:
            return problems
    try:
        ds = open_dataset(path, allow_incomplete=True)
    except StoreError as exc:
        return [str(exc)]
    if not ds.complete:
        problems.append("/: root attribute complete is false (the build did not finish)")
    if not ds.objects:
        problems.append("/: no objects")
    for oname in ds.objects:
        try:
            problems += _validate_object(ds, oname, mesh_check, mesh_samples)
        except StoreError as exc:
            problems.append(str(exc))
    return problems


def _validate_object(ds: Dataset, oname: str, mesh_check: bool, mesh_samples: int) -> list[str]:
    if oname not in ds.root:
        return [f"{oname}: group missing"]
    obj = ds.object(oname)
    out = []
    for name in OBJECT_ARRAYS:
        if name not in obj.group:
            return [f"{oname}/{name}: array missing"]
    pts, nrm = obj.points, obj.normals
    P = len(pts)
    if pts.shape != (P, 3) or nrm.shape != (P, 3):
        out.append(f"{oname}/object_points: shape {pts.shape} and object_normals {nrm.shape} disagree")
    if not np.isfinite(pts).all():
        out.append(f"{oname}/object_points: non-finite values")
    mesh_cache: dict = {}  # the object mesh, loaded (and repaired) once for all its hands
    for hname in obj.hands:
        if hname not in obj.group:
            out.append(f"{oname}/{hname}: group missing")
            continue
        h = obj.hand(hname)
        pre = f"{oname}/{hname}"
        missing = [n for n in HAND_ARRAYS if n not in h.group]
        if missing:
            out.append(f"{pre}/{missing[0]}: array missing")
            continue
        G = len(h)
        for n in HAND_ARRAYS:
            if h.group[n].shape[0] != G:
                out.append(f"{pre}/{n}: {h.group[n].shape[0]} scenes, split has {G}")
        if out:
            continue
        done = h.array("scene_done")
        if not done.all():
            out.append(f"{pre}/scene_done: scenes {np.flatnonzero(~done)[:5].tolist()} not written")
        split = h.array("split")
        if not np.isin(split, [0, 1, 2]).all():
            out.append(f"{pre}/split: values outside 0 (train), 1 (test), 2 (unused)")
        counts = {s: int((split == k).sum()) for k, s in enumerate(SPLITS)}
        if counts != h.attrs.get("split_counts"):
            out.append(f"{pre}/split: counts {counts} differ from attrs split_counts {h.attrs.get('split_counts')}")
        if h.group["q"].shape[1] != len(h.joint_names):
            out.append(f"{pre}/q: {h.group['q'].shape[1]} joints, attrs joint_names has {len(h.joint_names)}")
        cm = h.array("contact_map")
        if cm.shape[1] != P:
            out.append(f"{pre}/contact_map: {cm.shape[1]} points, object_points has {P}")
        if not (np.isfinite(cm).all() and cm.min() >= 0 and cm.max() <= 1):
            out.append(f"{pre}/contact_map: values outside [0, 1]")
        for i in range(G):
            if not done[i]:
                continue
            xyz, val = h.sdf(i)
            N = len(val)
            if xyz.shape != (N, 3) or val.shape != (N, 2) or not np.isfinite(val).all():
                out.append(f"{pre}/sdf_value: scene {i} has shape {val.shape} or non-finite values")
                break
            inside = (val < 0).any(axis=1)
            if not (inside[: N // 2].all() and not inside[N // 2:].any()):
                out.append(f"{pre}/sdf_value: scene {i} is not ordered inside-then-outside")
                break
            n = int(h.array("cloud_count", i))
            if not 0 < n <= h.group["cloud_points"].shape[1]:
                out.append(f"{pre}/cloud_count: scene {i} has {n} points")
                break
        if mesh_check and not out and G:
            out += _mesh_sign_check(obj, h, mesh_samples, mesh_cache)
    return out


def _mesh_sign_check(obj: ObjectData, h: HandData, n: int, cache: dict) -> list[str]:
    """Recompute the SDF of a sample of stored queries from the meshes and compare signs
    (``cache`` keeps the object mesh between the hands of one object)."""
    from ngdata.hands import load_hand
    from ngdata.sdf import SignedDistance

    try:
        if "object" not in cache:
            cache["object"] = obj.load_object()
        mesh = cache["object"]
        hand = load_hand(h.name)
    except NgDataError as exc:
        log.warning("%s/%s: mesh sign check skipped (%s)", obj.name, h.name, exc)
        return []
    rng = np.random.default_rng(0)
    bad = []
    for i in sorted({0, len(h) - 1}):
        xyz, val = h.sdf(i)
        pick = rng.choice(len(xyz), size=min(n, len(xyz)), replace=False)
        x_m = obj.to_metres(xyz[pick])
        d_obj = mesh.signed_distance(x_m) / obj.scale_m
        hm = hand.mesh(h.array("T_base", i), h.array("q", i))
        d_hand = SignedDistance(hm.vertices, hm.faces, sign="winding")(x_m) / obj.scale_m
        for col, d in ((0, d_obj), (1, d_hand)):
            sure = np.abs(d) > 2e-3
            agree = np.mean(np.sign(d[sure]) == np.sign(val[pick, col][sure])) if sure.any() else 1.0
            if agree < 0.98:
                what = "object" if col == 0 else "hand"
                bad.append(f"{obj.name}/{h.name}/sdf_value: scene {i} {what} signs agree with the mesh on only "
                           f"{100 * agree:.1f} % of sampled queries")
    return bad


# --------------------------------------------------------------------------------------------- pack / info
def pack(path: str | Path, out_zip: str | Path) -> Path:
    """Write the store folder ``path`` as one zip (entries stored uncompressed, chunks are already
    compressed) with a SHA-256 manifest; the zip is written beside and renamed when complete."""
    path, out_zip = Path(path), Path(out_zip)
    ds = open_dataset(path)  # refuses incomplete / foreign stores
    del ds
    files = sorted(p for p in path.rglob("*") if p.is_file())
    tmp = out_zip.with_name(out_zip.name + ".partial")
    lines = []
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
        for f in files:
            rel = f.relative_to(path).as_posix()
            data = f.read_bytes()
            lines.append(f"{_sha256(data)}  {rel}")
            z.writestr(rel, data)
        z.writestr(MANIFEST, "\n".join(lines) + "\n")
    tmp.replace(out_zip)
    return out_zip


def store_size_bytes(path: Path) -> int:
    path = Path(path)
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def info(path: str | Path) -> dict:
    """Objects, hands, grasp and scene counts per split, and sizes of a store."""
    ds = open_dataset(path, allow_incomplete=True)
    out = {"path": str(path), "schema": ds.attrs.get("schema"), "schema_version": ds.attrs.get("schema_version"),
           "complete": ds.complete, "size_bytes": store_size_bytes(ds.path), "objects": {}}
    total = dict.fromkeys(SPLITS, 0)
    for oname in ds.objects:
        obj = ds.object(oname)
        hands = {}
        for hname in obj.hands:
            h = obj.hand(hname)
            counts = {s: int(len(h.split_indices(s))) for s in SPLITS}
            for s in SPLITS:
                total[s] += counts[s]
            hands[hname] = {"grasps": len(h), **counts, "done": int(h.array("scene_done").sum()),
                            "sim_success_rate": float(np.mean(h.array("sim_success"))) if len(h) else None}
        out["objects"][oname] = {"scale_m": obj.scale_m, "points": int(len(obj.points)), "hands": hands}
    scenes = sum(total.values())
    out.update({"scenes": scenes, "per_split": total,
                "size_per_scene_bytes": out["size_bytes"] / scenes if scenes else None})
    for key in ("created", "build_seconds"):
        if key in ds.attrs:
            out[key] = ds.attrs[key]
    return out
