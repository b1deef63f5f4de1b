"""The dataset store's schema in code: one table of array specs.

The writer (:mod:`ngdata.build`), the reader and the validator (:mod:`ngdata.store`) and the array
tables of docs/dataset_format.md all come from :data:`OBJECT_SPECS` and :data:`HAND_SPECS`.

Shapes are written with named dimensions, resolved per hand group from its ``dims`` attribute:

- ``G`` grasps (scenes) of the hand, ``D`` the hand's independent joints,
- ``P`` object points, ``N`` SDF samples per scene, ``M`` cloud points kept per scene, ``V`` views.

Every array is written with a CRC32C checksum on each chunk (Zarr v3's ``crc32c`` codec, checked on
every read), every chunk written even where it equals the fill value (so a missing chunk is damage,
never an elision), and a SHA-256 digest of its decoded contents in its group's ``sha256``
attribute (so arrays swapped with each other, or edited and re-checksummed, are caught).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

#: The store layout's version: 1.1 adds chunk checksums, array digests and the ``dims`` attribute.
SCHEMA = "ngdata.dataset"
SCHEMA_VERSION = "1.1.0"


@dataclass(frozen=True)
class ArraySpec:
    """One array of the store: its dtype, shape (named dims), chunking, fill value and meaning."""

    name: str
    dtype: str  # numpy dtype name
    shape: tuple  # named dims ("G", "P", ...) and ints
    unit: str
    frame: str
    meaning: str
    per_scene: bool = False  # chunked one scene per chunk along G (else one chunk)
    fill: float | int | bool = 0

    def resolve(self, dims: dict) -> tuple[int, ...]:
        """The concrete shape for a group's ``dims``."""
        return tuple(int(dims[d]) if isinstance(d, str) else int(d) for d in self.shape)

    def chunks(self, shape: tuple[int, ...]) -> tuple[int, ...]:
        return (1, *shape[1:]) if self.per_scene else tuple(max(1, s) for s in shape)

    def chunk_keys(self, shape: tuple[int, ...]) -> list[str]:
        """The Zarr v3 keys (relative to the array) of every chunk of an array of ``shape``."""
        if not all(shape):
            return []
        rest = "/0" * (len(shape) - 1)
        n = shape[0] if self.per_scene else 1
        return [f"c/{i}{rest}" for i in range(n)]

    @property
    def shape_text(self) -> str:
        return "(" + ", ".join(str(d) for d in self.shape) + ("," if len(self.shape) == 1 else "") + ")"


OBJECT_SPECS: dict[str, ArraySpec] = {s.name: s for s in (
    ArraySpec("object_points", "float32", ("P", 3), "normalised", "object",
              "the fixed object point set of every contact map of this object: farthest-point samples of the "
              "surface (P = `contact.points`, 2,048 by default)"),
    ArraySpec("object_normals", "float32", ("P", 3), "1", "object", "outward unit normals at `object_points`"),
)}

HAND_SPECS: dict[str, ArraySpec] = {s.name: s for s in (
    ArraySpec("T_base", "float64", ("G", 4, 4), "m", "object", "pose of the hand's base (root link) frame"),
    ArraySpec("q", "float64", ("G", "D"), "rad|m", "-", "joint values, in the order of attribute `joint_names`"),
    ArraySpec("grasp_id", "int32", ("G",), "1", "-", "index of the grasp in the sampler's farthest-point selection"),
    ArraySpec("epsilon_l1", "float64", ("G",), "1", "-",
              "Ferrari-Canny epsilon of the L1 grasp wrench space (torques / max object radius)"),
    ArraySpec("volume_l1", "float64", ("G",), "1", "-", "volume of the L1 grasp wrench space"),
    ArraySpec("epsilon_linf", "float64", ("G",), "1", "-", "Ferrari-Canny epsilon of the L-infinity grasp wrench space"),
    ArraySpec("sim_success", "bool", ("G",), "1", "-",
              "physics check (the store's `physics.engine`): object held (< 2 cm) under gravity from six directions",
              fill=False),
    ArraySpec("sim_displacement_m", "float32", ("G", 6), "m", "object",
              "object displacement under gravity along +x, -x, +y, -y, +z, -z; NaN after the first drop"),
    ArraySpec("split", "int8", ("G",), "1", "-", "0 train, 1 test, 2 unused (a seeded permutation)"),
    ArraySpec("contact_map", "float32", ("G", "P"), "1", "-",
              "phi = exp(-d / alpha) in (0, 1] at each object point; d = distance to the posed hand's surface "
              "(0 inside it)", per_scene=True),
    ArraySpec("sdf_xyz", "float32", ("G", "N", 3), "normalised", "object",
              "SDF query points; the first N/2 inside the object or the hand, the last N/2 outside both",
              per_scene=True),
    ArraySpec("sdf_value", "float32", ("G", "N", 2), "normalised", "-",
              "signed distance to the object (column 0) and to the hand (column 1), negative inside", per_scene=True),
    ArraySpec("cloud_points", "float32", ("G", "M", 3), "normalised", "object",
              "fused multi-view labelled cloud; the first `cloud_count` rows valid, the rest zero", per_scene=True),
    ArraySpec("cloud_normals", "float32", ("G", "M", 3), "1", "object",
              "unit normals of the cloud points, facing the camera that saw the point; padding rows zero",
              per_scene=True),
    ArraySpec("cloud_labels", "int16", ("G", "M"), "1", "-",
              "0 object, k >= 1 hand link `link_names[k - 1]`, -1 padding", per_scene=True, fill=-1),
    ArraySpec("cloud_camera", "int16", ("G", "M"), "1", "-", "view that saw each point, -1 padding",
              per_scene=True, fill=-1),
    ArraySpec("cloud_count", "int32", ("G",), "1", "-", "valid cloud points per scene", per_scene=True),
    ArraySpec("camera_extrinsics", "float32", ("G", "V", 4, 4), "m", "object",
              "world (object frame, metres) to camera, OpenGL axes (x right, y up, looking down -z)", per_scene=True),
    ArraySpec("camera_intrinsics", "float32", ("G", 4), "px", "-", "fx, fy, cx, cy of the square images",
              per_scene=True),
    ArraySpec("scene_done", "bool", ("G",), "1", "-", "scene i was written completely (set after its other arrays)",
              per_scene=True, fill=False),
)}

#: The small per-grasp arrays written at layout (one chunk each); the others are written per scene.
LAYOUT_ARRAYS = tuple(n for n, s in HAND_SPECS.items() if not s.per_scene)


def codecs():
    """The codec chain of every array: zstd compression, then a CRC32C checksum of each chunk."""
    from zarr.codecs import Crc32cCodec, ZstdCodec

    return [ZstdCodec(level=0, checksum=False), Crc32cCodec()]


def create_array(group, spec: ArraySpec, dims: dict, data: np.ndarray | None = None):
    """Create ``spec``'s array in ``group`` (shape from ``dims``), checksummed, with its unit, frame
    and meaning as attributes; ``data`` (cast to the spec's dtype) is written when given."""
    shape = spec.resolve(dims)
    a = group.create_array(spec.name, shape=shape, chunks=spec.chunks(shape), dtype=spec.dtype,
                           fill_value=spec.fill, compressors=codecs(), config={"write_empty_chunks": True})
    if data is not None:
        data = np.asarray(data)
        if data.shape != shape:
            raise ValueError(f"{spec.name}: data of shape {data.shape}, the schema says {shape}")
        a[...] = data.astype(spec.dtype, copy=False)
    a.attrs.update({"unit": spec.unit, "frame": spec.frame, "meaning": spec.meaning})
    return a


def digest(array, read=None) -> str:
    """SHA-256 of an array's decoded contents: its little-endian dtype, its shape, then its C-order
    little-endian bytes. Read in blocks along the first axis, so ``array`` may be a numpy or a zarr
    array of any size; ``read(array, index)`` reads one block (default ``np.asarray(array[index])``)."""
    read = read or (lambda a, index: np.asarray(a[index]))
    le = np.dtype(array.dtype).newbyteorder("<")
    shape = tuple(int(s) for s in array.shape)
    h = hashlib.sha256(f"{le.str}{shape}".encode())
    if not shape:
        h.update(np.ascontiguousarray(read(array, ()), dtype=le).tobytes())
        return h.hexdigest()
    row = le.itemsize * int(np.prod(shape[1:], dtype=np.int64))
    step = max(1, (16 << 20) // max(1, row))  # ~16 MiB per block
    for i in range(0, shape[0], step):
        h.update(np.ascontiguousarray(read(array, slice(i, i + step)), dtype=le).tobytes())
    return h.hexdigest()


#: The attributes each kind of group's ``sha256["@attrs"]`` digest covers (those that decide how its
#: arrays are read: an edit to one of them is caught like an edit to an array).
ROOT_ATTRS = ("schema", "schema_version", "data_version", "objects", "hands", "seed", "build_key", "settings")
OBJECT_ATTRS = ("object", "source", "source_sha256", "hands", "offset_m", "scale_m", "normalisation", "alpha",
                "alpha_unit", "alpha_m", "dims", "build_key", "unit")
HAND_ATTRS = ("hand", "joint_names", "link_names", "dims", "split_counts")


def attrs_digest(attrs: dict, keys: tuple[str, ...]) -> str:
    """SHA-256 of the canonical JSON of ``attrs``' values for ``keys`` (absent keys as null)."""
    doc = {k: attrs.get(k) for k in keys}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def group_digests(group, specs: dict[str, ArraySpec], attr_keys: tuple[str, ...]) -> dict:
    """A group's ``sha256`` attribute: each of its ``specs`` arrays' :func:`digest` and, under
    ``"@attrs"``, the :func:`attrs_digest` of its ``attr_keys`` (the root has no arrays: ``specs={}``)."""
    return {**{name: digest(group[name]) for name in specs}, "@attrs": attrs_digest(dict(group.attrs), attr_keys)}


def codec_problem(array) -> str | None:
    """What differs between ``array``'s codec chain and the schema's (bytes, little-endian where the
    dtype has more than one byte; zstd level 0; crc32c), or None."""
    chain = [c.to_dict() for c in getattr(array.metadata, "codecs", ())]
    names = [c.get("name") for c in chain]
    if names != ["bytes", "zstd", "crc32c"]:
        return f"codecs {names}, the schema says ['bytes', 'zstd', 'crc32c'] (the crc32c is each chunk's checksum)"
    endian = (chain[0].get("configuration") or {}).get("endian")
    if np.dtype(array.dtype).itemsize > 1 and endian != "little":
        return f"bytes codec endian {endian!r}, the schema says 'little'"
    return None


def version_tuple(text) -> tuple[int, ...] | None:
    """``"1.1.0"`` -> ``(1, 1, 0)``; None for text that is not a dotted version."""
    try:
        return tuple(int(x) for x in str(text).split("."))
    except ValueError:
        return None


def markdown_table(specs: dict[str, ArraySpec]) -> str:
    """The docs table of ``specs`` (docs/dataset_format.md holds this text; a test compares them)."""
    rows = ["| array | shape | dtype | chunks | fill | unit | frame | meaning |", "|---|---|---|---|---|---|---|---|"]
    for s in specs.values():
        fill = str(s.fill).lower() if isinstance(s.fill, bool) else s.fill
        rows.append(f"| `{s.name}` | {s.shape_text} | {s.dtype} | {'one scene' if s.per_scene else 'one'} | {fill} | "
                    f"{s.unit.replace('|', chr(92) + '|')} | {s.frame} | {s.meaning} |")
    return "\n".join(rows)
