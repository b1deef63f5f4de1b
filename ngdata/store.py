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

import contextlib
import hashlib
import logging
import os
import tempfile
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ngdata.errors import NgDataError, UnknownNameError
from ngdata.schema import (
    HAND_ATTRS,
    HAND_SPECS,
    OBJECT_ATTRS,
    OBJECT_SPECS,
    ROOT_ATTRS,
    SCHEMA,
    SCHEMA_VERSION,
    ArraySpec,
    attrs_digest,
    codec_problem,
    digest,
    group_digests,
    version_tuple,
)

log = logging.getLogger(__name__)

# The dataset card (README.md, preview.png) sits beside the Zarr metadata, and consolidated metadata
# is an extension of Zarr v3; both are intended here.
warnings.filterwarnings("ignore", message=r"Object at .* is not recognized as a component", category=UserWarning)
warnings.filterwarnings("ignore", message=r"Consolidated metadata is currently not part", category=UserWarning)

MANIFEST = "MANIFEST.sha256"
_VERIFIED: set = set()  # (store, object) of the objects ObjectData.verify passed in this process
SPLITS = ("train", "test", "unused")


class StoreError(NgDataError):
    """A store that is missing, foreign, of another schema version, damaged or inconsistent."""


_DAMAGED = "the store is damaged; `ngdata validate` lists every problem"


def child(group, name: str, where: str, kind: str | None = None):
    """``group[name]``, with a missing or unreadable member, or one of the wrong ``kind`` (``array``
    or ``group``), as a StoreError naming it (zarr raises KeyError, JSON and value errors)."""
    import zarr

    at = f"{where}/{name}" if where else name
    try:
        member = group[name]
    except KeyError:
        raise StoreError(f"{at}: missing from the store; {_DAMAGED}") from None
    except Exception as exc:  # noqa: BLE001 - invalid zarr.json: JSONDecodeError, ValueError, TypeError...
        raise StoreError(f"{at}: unreadable metadata ({type(exc).__name__}: {exc}); {_DAMAGED}") from None
    if kind is not None and not isinstance(member, zarr.Array if kind == "array" else zarr.Group):
        raise StoreError(f"{at}: a {'group' if kind == 'array' else 'array'} where the schema has "
                         f"{'an array' if kind == 'array' else 'a group'}; {_DAMAGED}")
    return member


def read(array, index, where: str) -> np.ndarray:
    """``array[index]`` as numpy, with a chunk that fails its CRC32C checksum or cannot be decoded
    (truncated, overwritten) as a StoreError naming the array."""
    try:
        return np.asarray(array[index])
    except Exception as exc:  # noqa: BLE001 - zarr and its codecs raise ValueError, RuntimeError, ...
        raise StoreError(f"{where}: a chunk is damaged ({type(exc).__name__}: {exc}); {_DAMAGED}") from None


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
        if type(exc).__name__ == "GroupNotFoundError":
            raise StoreError(f"{path}: not a Zarr v3 store (no group metadata, zarr.json, at its root)") from None
        raise StoreError(f"{path}: not a Zarr v3 store ({type(exc).__name__}: {exc})") from None


def check_schema(attrs: dict, path) -> None:
    """Refuse a foreign store or one of another major schema version, naming what was found."""
    if attrs.get("schema") != SCHEMA:
        raise StoreError(f"{path}: not an ngdata dataset (root attribute schema={attrs.get('schema')!r}, "
                         f"expected {SCHEMA!r})")
    found = str(attrs.get("schema_version", "?"))
    if version_tuple(found) is None or len(version_tuple(found)) != 3:
        raise StoreError(f"{path}: root attribute schema_version is {attrs.get('schema_version')!r}, not a "
                         "version (like 1.1.0)")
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
        return child(self.group, name, f"{self.object}/{self.name}", "array")

    def __len__(self) -> int:
        return int(self._arr("split").shape[0])

    @property
    def joint_names(self) -> list[str]:
        return list(self.attrs["joint_names"])

    @property
    def link_names(self) -> list[str]:
        return list(self.attrs["link_names"])

    def array(self, name: str, index=slice(None)) -> np.ndarray:
        """Any per-hand array (see :data:`ngdata.schema.HAND_SPECS`), optionally one scene or a slice."""
        if name not in HAND_SPECS:
            raise UnknownNameError("hand array", name, list(HAND_SPECS))
        arr = self._arr(name)
        if not isinstance(index, slice):
            if isinstance(index, bool) or not isinstance(index, int | np.integer):
                raise StoreError(f"{self.object}/{self.name}/{name}: scene index {index!r} is not a whole number")
            if not 0 <= index < arr.shape[0]:
                raise StoreError(f"{self.object}/{self.name}: scene {index} out of range 0..{arr.shape[0] - 1}")
        return read(arr, index, f"{self.object}/{self.name}/{name}")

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

    def __init__(self, group, name: str, root_attrs: dict | None = None, store_path: str | Path | None = None):
        self.group, self.name = group, name
        self.attrs = dict(group.attrs)
        self.root_attrs, self.store_path = root_attrs or {}, store_path

    @property
    def hands(self) -> list[str]:
        return list(self.attrs.get("hands", []))

    @property
    def offset_m(self) -> np.ndarray:
        """(3,) metres: the centre of the normalisation (object frame)."""
        v = self.attrs.get("offset_m")
        try:
            a = np.asarray(v, np.float64)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise StoreError(f"{self.name}: attribute offset_m is {v!r}, expected 3 finite numbers; {_DAMAGED}")
        return a

    @property
    def scale_m(self) -> float:
        """Metres per normalised unit (> 0)."""
        v = self.attrs.get("scale_m")
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
            raise StoreError(f"{self.name}: attribute scale_m is {v!r}, expected a positive number; {_DAMAGED}")
        return float(v)

    def verify(self) -> None:
        """Check this object's arrays against the schema and their digests (every chunk read, so
        CRC-checked), and its attributes against their digests: what a reader that loads a whole
        object (training) runs first. Raises StoreError at the first problem."""
        if not has_checksums(self.root_attrs):
            return  # (open_dataset warned that a store of this schema cannot be verified)
        key = (str(Path(self.store_path).resolve()), self.name)  # once per process and object
        if key in _VERIFIED:
            return
        problems = _object_problems(self)
        if not problems:
            _VERIFIED.add(key)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise StoreError(f"{problems[0]}{more}; {_DAMAGED}")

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
        """(P, 3) the fixed object point set, normalised units."""
        return read(child(self.group, "object_points", self.name), slice(None), f"{self.name}/object_points")

    @property
    def normals(self) -> np.ndarray:
        """(P, 3) outward unit normals at :attr:`points`."""
        return read(child(self.group, "object_normals", self.name), slice(None), f"{self.name}/object_normals")

    def hand(self, name: str) -> HandData:
        if name not in self.hands:
            raise UnknownNameError(f"hand in {self.name}", name, self.hands)
        return HandData(child(self.group, name, self.name, "group"), self.name, name)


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
        """The build finished: the root attribute ``complete`` is the JSON value true (not a string)."""
        return self.attrs.get("complete") is True

    def object(self, name: str) -> ObjectData:
        if name not in self.objects:
            raise UnknownNameError(f"object in {self.path}", name, self.objects)
        return ObjectData(child(self.root, name, "", "group"), name, self.attrs, self.path)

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


def open_dataset(path: str | Path, allow_incomplete: bool = False, verify: bool = True) -> Dataset:
    """Open a store folder or packed zip, checking its schema and that the build finished.

    With ``verify`` (the default) a packed zip's every file is checked against its SHA-256 manifest,
    and a folder's every expected chunk is checked to exist (a missing chunk would read as the fill
    value); each chunk's CRC32C is checked whenever it is read. ``verify=False`` skips the first two
    and says so in the log. :func:`validate` checks everything (digests, invariants, meshes).
    """
    if isinstance(path, bytes):
        path = os.fsdecode(path)
    if not isinstance(path, str | os.PathLike):
        raise StoreError(f"open_dataset: path {path!r} is a {type(path).__name__}, expected a str or a Path")
    path = Path(path)
    if verify and path.is_file() and zipfile.is_zipfile(path):
        problems = _check_manifest(path)
        if problems:
            raise StoreError(f"{path}: the packed store differs from its manifest ({problems[0]}); "
                             "it was altered or damaged after `ngdata pack`")
    ds = _open(path, allow_incomplete)
    if not verify:
        log.info("%s: opened without verifying its manifest or chunks (verify=False)", path)
    elif has_checksums(ds.attrs):
        keys, odd = _listing(path)
        if odd:
            raise StoreError(f"{path}: {odd[0]} (a store holds only its own regular files); {_DAMAGED}")
        missing = missing_chunks(ds, keys)
        if missing:
            more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
            raise StoreError(f"{path}: {missing[0]}{more}; {_DAMAGED}")
    else:
        log.warning("%s: schema %s predates chunk checksums (1.1): its chunks cannot be verified",
                    path, ds.attrs.get("schema_version"))
    return ds


def _open(path: Path, allow_incomplete: bool) -> Dataset:
    """The store's root, its schema and ``complete`` checked; nothing verified."""
    root = _open_root(path)
    attrs = dict(root.attrs)
    check_schema(attrs, path)
    complete = attrs.get("complete", False)
    if not isinstance(complete, bool):
        raise StoreError(f"{path}: root attribute complete is {complete!r} ({type(complete).__name__}), "
                         "expected true or false")
    if not complete and not allow_incomplete:
        raise StoreError(f"{path}: the build of this store did not finish (root attribute complete=false); "
                         "run the same `ngdata build` again to resume it")
    return Dataset(root, path)


def has_checksums(attrs: dict) -> bool:
    """The store's schema version has chunk checksums, digests and ``dims`` (1.1 on)."""
    return (version_tuple(attrs.get("schema_version")) or (0,)) >= (1, 1)


# --------------------------------------------------------------------------------------------- validate
def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _check_manifest(path: Path) -> list[str]:
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        return [f"{path}: not a readable zip ({exc})"]
    with z:
        names = set(z.namelist())
        if MANIFEST not in names:
            return [f"{path}: {MANIFEST} is missing from the packed store"]
        problems = []
        listed = {}
        for line in z.read(MANIFEST).decode(errors="replace").splitlines():
            digest_hex, _, name = line.partition("  ")
            listed[name] = digest_hex
        for name, digest_hex in listed.items():
            if name not in names:
                problems.append(f"{name}: listed in {MANIFEST} but missing from the zip")
                continue
            try:
                ok = _sha256(z.read(name)) == digest_hex
            except (zipfile.BadZipFile, OSError, ValueError) as exc:  # a damaged entry (its zip CRC fails)
                problems.append(f"{name}: unreadable in the zip ({exc})")
                continue
            if not ok:
                problems.append(f"{name}: SHA-256 differs from {MANIFEST}")
        extra = sorted(names - set(listed) - {MANIFEST})
        if extra:
            problems.append(f"{extra[0]}: in the zip but not in {MANIFEST}")
        return problems


def store_keys(path: Path) -> set[str]:
    """Every file of a store (folder or zip), as posix paths relative to its root."""
    return _listing(path)[0]


def _listing(path: Path) -> tuple[set[str], list[str]]:
    """(every regular file, every other entry: symbolic links, pipes, devices, sockets) of a store,
    as posix paths relative to its root (with what each odd entry is); links are not followed."""
    import stat

    path = Path(path)
    if path.is_file():
        with zipfile.ZipFile(path) as z:
            return {n for n in z.namelist() if not n.endswith("/")}, []
    keys, odd = set(), []
    for dirpath, dirnames, filenames in os.walk(path):
        for n in (*dirnames, *filenames):
            full = Path(dirpath) / n
            rel = full.relative_to(path).as_posix()
            mode = full.lstat().st_mode
            if stat.S_ISLNK(mode):
                odd.append(f"{rel} is a symbolic link")
            elif stat.S_ISREG(mode):
                keys.add(rel)
            elif not stat.S_ISDIR(mode):
                odd.append(f"{rel} is not a regular file (a pipe, device or socket)")
    return keys, sorted(odd)


def _groups(ds: Dataset):
    """(prefix, group, specs) of every object and hand group the root lists (schema order)."""
    for oname in ds.objects:
        og = child(ds.root, oname, "", "group")
        yield oname, og, OBJECT_SPECS
        hands = og.attrs.get("hands", [])
        for hname in hands if isinstance(hands, list) else []:
            yield f"{oname}/{hname}", child(og, str(hname), oname, "group"), HAND_SPECS


def missing_chunks(ds: Dataset, keys: set[str]) -> list[str]:
    """'<array>: chunk <key> is missing' for every expected chunk of every array that is not in
    ``keys`` (a chunk that is absent reads as the fill value, so absence is damage). In a store
    whose build has not finished, only the chunks of laid-out objects and of done scenes are expected."""
    return _expected_files(ds, keys)[0]


def _expected_files(ds: Dataset, keys: set[str]) -> tuple[list[str], set[str]]:
    """(the missing-chunk messages, every file the schema expects: metadata, chunks, the card)."""
    out, expected = [], {"zarr.json", "README.md", "preview.png", MANIFEST}
    for prefix, grp, specs in _groups(ds):
        expected.add(f"{prefix}/zarr.json")
        laid_out = ds.complete or grp.attrs.get("layout_done", "/" in prefix)
        done = None
        if laid_out and not ds.complete and specs is HAND_SPECS:
            done = read(child(grp, "scene_done", prefix, "array"), slice(None), f"{prefix}/scene_done")
        dims = grp.attrs.get("dims")
        for name, spec in specs.items():
            if not laid_out and name not in grp:
                continue
            arr = child(grp, name, prefix, "array")
            expected.add(f"{prefix}/{name}/zarr.json")
            try:
                want = spec.resolve(dims)
            except (KeyError, TypeError, ValueError):
                want = None
            if tuple(arr.shape) != want:  # never enumerate the chunks of an edited shape (10^12 of them)
                out.append(f"{prefix}/{name}: shape {tuple(arr.shape)}, the schema says {spec.shape_text}"
                           + (f" = {want}" if want else f" (attribute dims is {dims!r})"))
                continue
            ks = spec.chunk_keys(tuple(arr.shape))
            expected.update(f"{prefix}/{name}/{k}" for k in ks)
            if not laid_out:
                continue
            if done is not None and spec.per_scene:
                ks = [k for k, d in zip(ks, done, strict=True) if d]
            out += [f"{prefix}/{name}: chunk {k} is missing" for k in ks if f"{prefix}/{name}/{k}" not in keys]
    return out, expected


def _consolidated_problems(path: Path, keys: set[str]) -> list[str]:
    """The root zarr.json's consolidated copy of every node's metadata must be that node's own
    zarr.json (ngdata reads the nodes; a plain ``zarr.open_group`` reads the copy)."""
    import json

    try:
        root = json.loads(_read_file(path, "zarr.json"))
    except (OSError, KeyError, ValueError) as exc:
        return [f"zarr.json: unreadable ({exc})"]
    copies = ((root.get("consolidated_metadata") or {}).get("metadata") or {}) if isinstance(root, dict) else {}
    out = []
    for node, meta in sorted(copies.items()):
        name = f"{node}/zarr.json"
        if name not in keys:
            continue  # (a missing node is reported as such)
        try:
            own = json.loads(_read_file(path, name))
        except (OSError, KeyError, ValueError):
            continue  # (reported where the node is read)
        strip = ("consolidated_metadata",)  # (zarr adds an empty one to each group's copy)
        if {k: v for k, v in own.items() if k not in strip} != {k: v for k, v in meta.items() if k not in strip}:
            out.append(f"{node}: the consolidated copy of its metadata in the root zarr.json differs from "
                       f"{name} (edited)")
    return out


def _root_problems(ds: Dataset) -> list[str]:
    """The root attributes' types and consistency, and their digest."""
    a, out = ds.attrs, []
    objects, hands = a.get("objects"), a.get("hands")
    for key, v in (("objects", objects), ("hands", hands)):
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
            out.append(f"/: root attribute {key} is {v!r}, expected a list of names")
        elif len(set(v)) != len(v):
            out.append(f"/: root attribute {key} names {sorted({x for x in v if v.count(x) > 1})} more than once")
    for key in ("data_version", "seed"):
        v = a.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            out.append(f"/: root attribute {key} is {v!r}, expected a whole number >= 0")
    if out:
        return out
    recorded = a.get("sha256")
    if not isinstance(recorded, dict) or recorded.get("@attrs") != attrs_digest(a, ROOT_ATTRS):
        out.append(f"/: root attributes ({', '.join(ROOT_ATTRS)}) differ from their recorded digest (edited)")
    return out


def validate(path: str | Path, mesh_check: bool = True, mesh_samples: int = 512) -> list[str]:
    """Every broken invariant of a store, as messages naming the array (empty list: valid).

    Checks, in order: a zip's manifest; the schema and root attributes; every array's dtype, shape,
    chunks, fill value and codecs against :mod:`ngdata.schema`; that every chunk exists and no
    other file does (nor a symbolic link); every array's SHA-256 digest (which reads, and so
    CRC-checks, every chunk) and each group's attributes' digest; the invariants of the values
    (:func:`_hand_invariants`); and, with ``mesh_check``, a sample of scenes against the meshes
    (SDF signs, cloud and object points on their surfaces, joints within their limits, the hand's
    joint and link names).
    """
    path = Path(path)
    if not path.exists():
        return [f"{path}: no such dataset store"]
    problems: list[str] = []
    if path.is_file():
        if not zipfile.is_zipfile(path):
            return [f"{path}: not a zip file nor a store folder"]
        problems += _check_manifest(path)
        if problems:
            return problems
    try:
        ds = _open(path, allow_incomplete=True)  # validate verifies everything below
    except StoreError as exc:
        return [str(exc)]
    if ds.attrs.get("complete") is not True:
        problems.append(f"/: root attribute complete is {ds.attrs.get('complete')!r} (the build did not finish)")
    if not has_checksums(ds.attrs):
        problems.append(f"/: schema version {ds.attrs.get('schema_version')} predates chunk checksums and "
                        f"digests ({SCHEMA_VERSION} has them): rebuild the store to verify it")
        return problems
    root_problems = _root_problems(ds)
    if root_problems:
        return [*problems, *root_problems]
    try:
        keys, links = _listing(path)
        missing, expected = _expected_files(ds, keys)
    except StoreError as exc:
        return [*problems, str(exc)]
    if links:  # reading a pipe or a device would block or never end: nothing more is read
        return [*problems, *(f"{k} (a store holds only its own regular files)" for k in links)]
    problems += missing
    consolidated = _consolidated_problems(path, keys)  # listed last: ngdata reads the nodes themselves
    extra = sorted(keys - expected)
    if extra:
        problems.append(f"{extra[0]}: a file the schema does not know{f' (and {len(extra) - 1} more)' if len(extra) > 1 else ''}")
    for oname in ds.objects:
        try:
            obj = ObjectData(child(ds.root, oname, "", "group"), oname)
            found = _object_problems(obj, root_hands=ds.attrs["hands"])
            if mesh_check and not problems and not found:
                found += _mesh_checks(obj, mesh_samples)
            problems += found
        except StoreError as exc:
            problems.append(str(exc))
    return problems + consolidated


def _dims_problem(dims, keys: str, prefix: str) -> str | None:
    if not isinstance(dims, dict) or any(k not in dims for k in keys):
        return f"{prefix}: attribute dims is {dims!r}, expected whole numbers for {', '.join(keys)}"
    bad = {k: v for k, v in dims.items() if isinstance(v, bool) or not isinstance(v, int) or v < 0}
    if bad:
        return f"{prefix}: attribute dims has {bad}, expected whole numbers >= 0"
    return None


def _check_specs(grp, specs: dict[str, ArraySpec], dims: dict, prefix: str) -> list[str]:
    """dtype, shape, chunks, fill value and the codec chain of each array against its spec."""
    out = []
    for name, spec in specs.items():
        arr = child(grp, name, prefix, "array")
        at = f"{prefix}/{name}"
        shape = spec.resolve(dims)
        if np.dtype(arr.dtype) != np.dtype(spec.dtype):
            out.append(f"{at}: dtype {arr.dtype}, the schema says {spec.dtype}")
        if tuple(arr.shape) != shape:
            out.append(f"{at}: shape {tuple(arr.shape)}, the schema says {spec.shape_text} = {shape}")
        elif tuple(arr.chunks) != spec.chunks(shape):
            out.append(f"{at}: chunks {tuple(arr.chunks)}, the schema says {spec.chunks(shape)}")
        fill = np.asarray(arr.fill_value).item() if arr.fill_value is not None else None
        if fill != spec.fill or type(fill) is not type(np.asarray(spec.fill, spec.dtype).item()):
            out.append(f"{at}: fill value {fill!r}, the schema says {spec.fill!r}")
        codec = codec_problem(arr)
        if codec:
            out.append(f"{at}: {codec}")
    return out


def _check_digests(grp, specs: dict[str, ArraySpec], prefix: str, attr_keys: tuple[str, ...]) -> list[str]:
    """Each array's digest, and the group's attributes' digest, against the group's ``sha256``
    attribute (catches arrays swapped with each other, edits whose chunks were re-checksummed, and
    edited attributes)."""
    recorded = grp.attrs.get("sha256")
    if not isinstance(recorded, dict):
        return [f"{prefix}: attribute sha256 (the arrays' digests) is missing"]
    out = []
    if recorded.get("@attrs") != attrs_digest(dict(grp.attrs), attr_keys):
        out.append(f"{prefix}: attributes ({', '.join(attr_keys)}) differ from their recorded digest (edited)")
    for name in specs:
        at = f"{prefix}/{name}"
        d = digest(child(grp, name, prefix, "array"), read=lambda a, i, at=at: read(a, i, at))
        if recorded.get(name) != d:
            out.append(f"{at}: contents differ from its recorded SHA-256 digest (edited, swapped or damaged)")
    return out


def _object_problems(obj: ObjectData, root_hands: list[str] | None = None) -> list[str]:
    """Schema, digests and invariants of one object group and its hand groups."""
    oname, og = obj.name, obj.group
    problem = _dims_problem(og.attrs.get("dims"), "P", oname)
    if problem:
        return [problem]
    out = _check_specs(og, OBJECT_SPECS, og.attrs["dims"], oname)
    if out:
        return out
    out += _check_digests(og, OBJECT_SPECS, oname, OBJECT_ATTRS)
    try:
        obj.scale_m, obj.offset_m  # noqa: B018 - their checks
    except StoreError as exc:
        out.append(str(exc).split("; the store")[0])
    pts, nrm = obj.points, obj.normals
    out += _unit_rows(nrm, f"{oname}/object_normals")
    if not np.isfinite(pts).all():
        out.append(f"{oname}/object_points: non-finite values")
    elif np.linalg.norm(pts, axis=1).max() > 1 + 1e-5:
        out.append(f"{oname}/object_points: points outside the unit sphere (max norm "
                   f"{np.linalg.norm(pts, axis=1).max():.3f}); normalised points lie inside it")
    hands = og.attrs.get("hands")
    if not isinstance(hands, list) or not hands or not all(isinstance(h, str) for h in hands):
        return [*out, f"{oname}: attribute hands is {hands!r}, expected a list of hand names"]
    if root_hands is not None and hands != root_hands:
        out.append(f"{oname}: attribute hands {hands} differs from the root's {root_hands}")
    groups = {k for k, _ in og.members(max_depth=0)}
    extra = sorted(groups - set(hands) - set(OBJECT_SPECS))
    if extra:
        out.append(f"{oname}/{extra[0]}: a member the schema does not know (not in attribute hands)")
    for hname in dict.fromkeys(hands):
        h = HandData(child(og, hname, oname, "group"), oname, hname)
        pre = f"{oname}/{hname}"
        problem = _dims_problem(h.attrs.get("dims"), "GDPNMV", pre)
        if problem:
            out.append(problem)
            continue
        hdims = h.attrs["dims"]
        problems = _check_specs(h.group, HAND_SPECS, hdims, pre)
        if hdims["P"] != len(pts):
            problems.append(f"{pre}: dims P={hdims['P']} but {oname}/object_points has {len(pts)} points")
        names = h.attrs.get("joint_names")
        if not isinstance(names, list) or len(names) != hdims["D"]:
            problems.append(f"{pre}: attribute joint_names {names!r} does not name dims D={hdims['D']} joints")
        if h.attrs.get("hand") != hname:
            problems.append(f"{pre}: attribute hand is {h.attrs.get('hand')!r}, the group is {hname!r}")
        if problems:
            out += problems
            continue
        out += _check_digests(h.group, HAND_SPECS, pre, HAND_ATTRS) + _hand_invariants(h, hdims)
    return out


def _mesh_checks(obj: ObjectData, n: int) -> list[str]:
    """:func:`_mesh_check` for each hand of an object (the object mesh loaded once)."""
    cache: dict = {}
    out = []
    for hname in obj.hands:
        out += _mesh_check(obj, obj.hand(hname), n, cache)
    return out


def _unit_rows(v: np.ndarray, at: str, tol: float = 1e-3) -> list[str]:
    n = np.linalg.norm(v, axis=-1)
    bad = ~(np.abs(n - 1) <= tol)
    if bad.any():
        return [f"{at}: {int(bad.sum())} of {bad.size} rows are not unit vectors (e.g. norm {n[bad][0]:.4g})"]
    return []


def rigid_mask(T: np.ndarray, tol: float = 1e-4) -> np.ndarray:
    """(...) True where a (..., 4, 4) matrix is a finite rigid transform: orthonormal rotation with
    det +1 and last row (0, 0, 0, 1), within ``tol``."""
    T = np.asarray(T, np.float64)
    finite = np.isfinite(T).all(axis=(-1, -2))
    T = np.where(finite[..., None, None], T, np.eye(4))
    R = T[..., :3, :3]
    orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-1, -2)) <= tol
    det = np.abs(np.linalg.det(R) - 1) <= tol
    last = np.abs(T[..., 3, :] - [0, 0, 0, 1]).max(axis=-1) <= tol
    return finite & orth & det & last


def _hand_invariants(h: HandData, dims: dict) -> list[str]:
    """What the values of one hand group must satisfy, whatever the data: catches arrays swapped,
    zeroed or edited (the digests catch the rest)."""
    pre = f"{h.object}/{h.name}"
    G, M, V = int(dims["G"]), int(dims["M"]), int(dims["V"])
    out = []

    def bad(name: str, mask: np.ndarray, what: str):
        if np.any(mask):
            idx = np.flatnonzero(np.asarray(mask).reshape(len(mask), -1).any(axis=1))
            out.append(f"{pre}/{name}: {what} (scenes {idx[:5].tolist()}{'...' if len(idx) > 5 else ''})")

    bad("T_base", ~rigid_mask(h.array("T_base")), "not a finite rigid transform")
    bad("q", ~np.isfinite(h.array("q")), "non-finite joint values")
    gid = h.array("grasp_id")
    if not np.array_equal(gid, np.arange(G)):
        out.append(f"{pre}/grasp_id: not 0..{G - 1} in order")
    e1, v1, einf = h.array("epsilon_l1"), h.array("volume_l1"), h.array("epsilon_linf")
    for name, v in (("epsilon_l1", e1), ("volume_l1", v1), ("epsilon_linf", einf)):
        bad(name, ~(v >= 0), "negative or NaN (a quality is >= 0)")
    bad("epsilon_l1", e1 > einf * (1 + 1e-6) + 1e-9,
        "above epsilon_linf (the L1 wrench space lies inside the L-infinity one)")
    disp, ok = h.array("sim_displacement_m"), h.array("sim_success")
    bad("sim_displacement_m", ok[:, None] & ~np.isfinite(disp), "NaN where sim_success says the object was held")
    split = h.array("split")
    bad("split", ~np.isin(split, [0, 1, 2]), "values outside 0 (train), 1 (test), 2 (unused)")
    counts = {s: int((split == k).sum()) for k, s in enumerate(SPLITS)}
    if counts != h.attrs.get("split_counts"):
        out.append(f"{pre}/split: counts {counts} differ from attribute split_counts {h.attrs.get('split_counts')}")
    done = h.array("scene_done")
    bad("scene_done", ~done, "scenes not written")
    n_links = len(h.attrs.get("link_names", []))
    cc = h.array("cloud_count")
    bad("cloud_count", ~((cc > 0) & (cc <= M)), f"outside 1..{M}")
    first = {}
    for i in range(G):  # scene by scene: memory bounded by one scene
        cm = h.array("contact_map", i)
        xyz, val = h.array("sdf_xyz", i), h.array("sdf_value", i)
        n = int(np.clip(cc[i], 0, M))
        pts, nrm = h.array("cloud_points", i), h.array("cloud_normals", i)
        lab, cam = h.array("cloud_labels", i), h.array("cloud_camera", i)
        ext, K = h.array("camera_extrinsics", i), h.array("camera_intrinsics", i)
        N = len(val)
        inside = (val < 0).any(axis=1)
        checks = {
            "contact_map": (not (np.isfinite(cm).all() and cm.min() >= 0 and 0 < cm.max() <= 1),
                            "values outside [0, 1], or none above 0"),
            "sdf_xyz": (not np.isfinite(xyz).all() or np.abs(xyz).max() > 2, "non-finite or beyond |x| = 2"),
            "sdf_value": (not np.isfinite(val).all() or not (inside[: N // 2].all() and not inside[N // 2:].any()),
                          "non-finite, or not the inside half then the outside half"),
            "cloud_points": (not np.isfinite(pts[:n]).all() or np.abs(pts[n:]).max(initial=0) > 0,
                             "non-finite points, or padding rows not zero"),
            "cloud_normals": (np.any(np.abs(np.linalg.norm(nrm[:n], axis=1) - 1) > 1e-3)
                              or np.abs(nrm[n:]).max(initial=0) > 0, "not unit vectors, or padding rows not zero"),
            "cloud_labels": (not ((lab[:n] >= 0) & (lab[:n] <= n_links)).all() or not (lab[n:] == -1).all()
                             , f"outside 0..{n_links}, or padding not -1"),
            "cloud_camera": (not ((cam[:n] >= 0) & (cam[:n] < V)).all() or not (cam[n:] == -1).all(),
                             f"outside 0..{V - 1}, or padding not -1"),
            "camera_extrinsics": (not rigid_mask(ext).all(), "not finite rigid transforms"),
            "camera_intrinsics": (not (np.isfinite(K).all() and (K > 0).all()), "not all positive"),
        }
        for name, (failed, what) in checks.items():
            if failed and name not in first:
                first[name] = (i, what)
    for name, (i, what) in first.items():
        out.append(f"{pre}/{name}: {what} (first in scene {i})")
    return out


def _mesh_check(obj: ObjectData, h: HandData, n: int, cache: dict) -> list[str]:
    """Recompute a sample of stored values from the meshes (``cache`` keeps the object mesh between
    the hands of one object): SDF signs, object and cloud points on their surfaces, joint limits."""
    from ngdata.hands import load_hand
    from ngdata.sdf import SignedDistance

    pre = f"{obj.name}/{h.name}"
    try:
        if "object" not in cache:
            cache["object"] = obj.load_object()
        mesh = cache["object"]
        hand = load_hand(h.name)
    except NgDataError as exc:
        log.warning("%s: mesh check skipped (%s)", pre, exc)
        return []
    bad = []
    model = {"joint_names": list(hand.joint_names), "link_names": list(hand.mesh_links)}
    for key, want in model.items():
        if h.attrs.get(key) != want:
            bad.append(f"{pre}: attribute {key} {h.attrs.get(key)!r} differs from the hand model's {want!r}")
    if bad:
        return bad  # the stored values cannot be compared with this hand model
    if "object_points" not in cache:
        cache["object_points"] = True
        d = np.abs(mesh.signed_distance(obj.to_metres(obj.points[:n])))
        if d.max() > SURFACE_TOL_M:
            bad.append(f"{obj.name}/object_points: {int((d > SURFACE_TOL_M).sum())} of {len(d)} sampled points lie "
                       f"off the object's surface (up to {1e3 * d.max():.1f} mm)")
    q = h.array("q")
    eps = 1e-6
    out_of = (q < hand.lower - eps) | (q > hand.upper + eps)
    if out_of.any():
        bad.append(f"{pre}/q: joint values outside the hand's limits (scenes "
                   f"{np.flatnonzero(out_of.any(axis=1))[:5].tolist()})")
        return bad  # the hand cannot be posed there: the checks below would fail for that reason
    rng = np.random.default_rng(0)
    for i in sorted({0, len(h) - 1}):
        xyz, val = h.sdf(i)
        pick = rng.choice(len(xyz), size=min(n, len(xyz)), replace=False)
        x_m = obj.to_metres(xyz[pick])
        d_obj = mesh.signed_distance(x_m) / obj.scale_m
        hm = hand.mesh(h.array("T_base", i), h.array("q", i))
        hand_sd = SignedDistance(hm.vertices, hm.faces, sign="winding")
        d_hand = hand_sd(x_m) / obj.scale_m
        for col, d in ((0, d_obj), (1, d_hand)):
            sure = np.abs(d) > 2e-3
            agree = np.mean(np.sign(d[sure]) == np.sign(val[pick, col][sure])) if sure.any() else 1.0
            if agree < 0.98:
                what = "object" if col == 0 else "hand"
                bad.append(f"{pre}/sdf_value: scene {i} {what} signs agree with the mesh on only "
                           f"{100 * agree:.1f} % of sampled queries")
        pts, _, lab = h.cloud(i)
        take = rng.choice(len(pts), size=min(n, len(pts)), replace=False)
        p_m, lab = obj.to_metres(pts[take]), lab[take]
        off = np.zeros(len(p_m))
        if (lab == 0).any():
            off[lab == 0] = np.abs(mesh.signed_distance(p_m[lab == 0]))
        if (lab > 0).any():
            off[lab > 0] = np.abs(hand_sd(p_m[lab > 0]))
        far = off > CLOUD_TOL_M
        if far.mean() > 0.01:
            bad.append(f"{pre}/cloud_points: scene {i}: {100 * far.mean():.1f} % of sampled points lie more than "
                       f"{1e3 * CLOUD_TOL_M:.0f} mm off the surface their label names")
    return bad


#: How far a stored object point may lie from the object's surface (float32 normalised coordinates).
SURFACE_TOL_M = 1e-4
#: How far a cloud point may lie from the surface its label names (the fused cloud's voxel averaging).
CLOUD_TOL_M = 3e-3


# --------------------------------------------------------------------------------------------- editing
@contextlib.contextmanager
def editing(path: str | Path):
    """Edit a store folder on purpose (re-labelled verdicts, a corrected attribute): yields its root
    group, open for writing, with every chunk written even where it equals the fill value; on a
    clean exit every group's digests are recorded again, so the edited store validates. The digests
    then vouch for the edit: use it only for changes you mean."""
    import zarr

    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path}: no such dataset store")
    if not path.is_dir():
        raise StoreError(f"{path}: not a store folder (a packed zip cannot be edited)")
    check_schema(dict(_open_root(path).attrs), path)
    problems = validate(path, mesh_check=False)
    if problems:  # the edit would record digests over damage
        raise StoreError(f"{path}: does not validate, so it is not edited ({len(problems)} problem(s); first: "
                         f"{problems[0]})")
    root = _open_root(path, mode="r+")
    with zarr.config.set({"array.write_empty_chunks": True}):
        yield root
        ds = Dataset(root, path)
        for _, grp, specs in _groups(ds):
            grp.attrs["sha256"] = group_digests(grp, specs, HAND_ATTRS if specs is HAND_SPECS else OBJECT_ATTRS)
        root.attrs["sha256"] = group_digests(root, {}, ROOT_ATTRS)
        zarr.consolidate_metadata(zarr.storage.LocalStore(str(path)))


# --------------------------------------------------------------------------------------------- pack / info
def pack(path: str | Path, out_zip: str | Path, overwrite: bool = False, mesh_check: bool = True) -> Path:
    """Write the store folder ``path`` as one zip (entries stored uncompressed, chunks are already
    compressed) with a SHA-256 manifest of every file.

    Refuses, before writing anything: a store that does not :func:`validate`, an existing target
    (unless ``overwrite``), a target inside the store. The zip is written to a temporary file in the
    target's folder and renamed over the target only when complete; on any failure it is removed.
    """
    path, out_zip = Path(path), Path(out_zip)
    if not path.is_dir():
        raise StoreError(f"{path}: not a store folder" + (" (it is a file: already packed?)" if path.is_file() else ""))
    _open(path, allow_incomplete=False)  # an ngdata store whose build finished, before the target is looked at
    if out_zip.exists() and out_zip.is_dir():
        raise StoreError(f"{out_zip}: is a folder; name the zip file to write")
    if out_zip.exists() and not overwrite:
        raise StoreError(f"{out_zip}: already exists; pass --overwrite to replace it")
    if out_zip.resolve().is_relative_to(path.resolve()):
        raise StoreError(f"{out_zip}: inside the store being packed; write the zip elsewhere")
    if not out_zip.parent.is_dir():
        raise StoreError(f"{out_zip.parent}: no such folder for the zip")
    problems = validate(path, mesh_check=mesh_check)
    if problems:
        raise StoreError(f"{path}: does not validate, so it is not packed ({len(problems)} problem(s); "
                         f"first: {problems[0]})")
    files = sorted(p for p in path.rglob("*") if p.is_file())
    try:
        fd, tmp_name = tempfile.mkstemp(dir=out_zip.parent, prefix=f".{out_zip.name}.", suffix=".partial")
    except OSError as exc:
        raise StoreError(f"{out_zip}: cannot be written in {out_zip.parent} ({exc.strerror or exc})") from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        lines = []
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
            for f in files:
                rel = f.relative_to(path).as_posix()
                data = f.read_bytes()
                lines.append(f"{_sha256(data)}  {rel}")
                z.writestr(rel, data)
            z.writestr(MANIFEST, "\n".join(lines) + "\n")
        os.replace(tmp, out_zip)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.filename not in (None, str(tmp), tmp):
            raise
        raise StoreError(f"{out_zip}: cannot be written ({exc.strerror or exc}); nothing was left there") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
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
