"""A corpus of hostile inputs, run as a user runs them: the installed ``ngdata`` script on damaged
stores, refused builds and packs, and bad meshes. Each case has its input, the exit code and the
words its one-line message must hold; none may print a traceback, and a case that names a path
to keep checks that the path is byte for byte as it was (nothing damaged by a refused command).

The CLI's own bad-input cases (every Hydra app of both CLIs) are the table of tests/test_cli_errors.py;
docs/errors.md counts the two tables together.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zarr

from tests.conftest import run_script, tampered_zip

#: The tiny store's build settings as ``ngdata build`` overrides (tests/conftest.py ``tiny_plan``).
TINY = ["objects=[cracker_box]", "hands=[fetch,panda,barrett]", "grasps_per_hand=4", "train_per_hand=3",
        "test_per_hand=1", "sampler.max_candidates=1024", "render.views=12", "render.size=96",
        "render.cloud_points=4000", "sdf.num_samples=4000", "build.workers=1"]


@dataclass
class Case:
    id: str
    kind: str  # silent | damage | traceback | misleading | geometry: the class of issue 42 it covers
    prepare: object  # (work: Path, out: Path) -> dict of names for the argv's {placeholders}
    argv: list[str]
    exit: int
    words: list[str]
    keep: str | None = None  # a placeholder naming a path that must not change
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------ preparations
def _store(out: Path, name="s") -> Path:
    dst = out / name
    shutil.copytree(out.parent / "tiny", dst)  # the tiny build's folder: dataset.zarr and work/
    return dst / "dataset.zarr"


def _digests_again(group) -> None:
    """Record a group's digests again (an edit that also re-records them: the invariants must catch it)."""
    from ngdata.schema import HAND_SPECS, digest

    group.attrs["sha256"] = {**group.attrs["sha256"], **{n: digest(group[n]) for n in HAND_SPECS}}


def _edit(store: Path, hand: str, fn) -> None:
    g = zarr.open_group(str(store), mode="r+", use_consolidated=False)[f"cracker_box/{hand}"]
    with zarr.config.set({"array.write_empty_chunks": True}):
        fn(g)
    _digests_again(g)


def p_delete(array, chunk):
    def f(out):
        s = _store(out)
        (s / array / chunk).unlink()
        return {"store": s}
    return f


def p_flip(out):
    s = _store(out)
    c = s / "cracker_box/panda/sdf_value/c/1/0/0"
    b = bytearray(c.read_bytes())
    b[len(b) // 2] ^= 0x01
    c.write_bytes(bytes(b))
    return {"store": s}


def p_truncate(out):
    s = _store(out)
    c = s / "cracker_box/fetch/cloud_points/c/0/0/0"
    c.write_bytes(c.read_bytes()[:100])
    return {"store": s}


def p_swap(a, b):
    def f(out):
        s = _store(out)
        (s / a / "c").rename(s / "tmp")
        (s / b / "c").rename(s / a / "c")
        (s / "tmp").rename(s / b / "c")
        return {"store": s}
    return f


def p_meta(path, key, value):
    def f(out):
        s = _store(out)
        m = s / path / "zarr.json"
        doc = json.loads(m.read_text())
        doc[key] = value
        m.write_text(json.dumps(doc))
        return {"store": s}
    return f


def p_root_attr(key, value):
    def f(out):
        s = _store(out)
        zarr.open_group(str(s), mode="r+", use_consolidated=False).attrs[key] = value
        return {"store": s}
    return f


def p_text(path, text):
    def f(out):
        s = _store(out)
        (s / path).write_text(text)
        return {"store": s}
    return f


def p_values(hand, fn):
    def f(out):
        s = _store(out)
        _edit(s, hand, fn)
        return {"store": s}
    return f


def _scale_T(g):
    T = g["T_base"][...]
    T[0, :3, :3] *= 1.2
    g["T_base"][...] = T


def _nan_T(g):
    T = g["T_base"][...]
    T[2, 0, 3] = np.nan
    g["T_base"][...] = T


def _zero_contact(g):
    g["contact_map"][1] = np.zeros(g["contact_map"].shape[1], np.float32)


def _wrong_labels(g):
    lab = g["cloud_labels"][0]
    lab[:10] = 99
    g["cloud_labels"][0] = lab


def _q_beyond_limits(g):
    q = g["q"][...]
    q[0, 0] = 50.0
    g["q"][...] = q


def _shift_cloud(g):
    g["cloud_points"][0] = g["cloud_points"][0] + np.float32(0.05) * (g["cloud_labels"][0] >= 0)[:, None]


def _swap_scenes(g):
    a, b = g["sdf_value"][0], g["sdf_value"][3]
    g["sdf_value"][0], g["sdf_value"][3] = b, a


def _eps_above_linf(g):
    e = g["epsilon_linf"][...]
    g["epsilon_l1"][...] = e * 2


def p_group_attr(group, key, value):
    def f(out):
        s = _store(out)
        g = zarr.open_group(str(s), mode="r+", use_consolidated=False)
        (g[group] if group else g).attrs[key] = value
        return {"store": s}
    return f


def p_symlink_chunk(out):
    s = _store(out)
    c = s / "cracker_box/fetch/contact_map/c/1/0"
    c.unlink()
    c.symlink_to("../2/0")
    return {"store": s}


def p_stray(out):
    s = _store(out)
    (s / "stray.bin").write_bytes(b"x")
    return {"store": s, "target": out / "p.zip"}


def p_array_as_group(out):
    s = _store(out)
    shutil.rmtree(s / "cracker_box/fetch/q")
    zarr.open_group(str(s), mode="r+", use_consolidated=False)["cracker_box/fetch"].create_group("q")
    return {"store": s}


def p_bad_old_chunk(out):
    d = p_build_dir(out)
    c = d["store"] / "cracker_box/fetch/contact_map/c/1/0"
    c.write_bytes(c.read_bytes()[:50])
    return d


def p_consolidated(out):
    s = _store(out)
    m = s / "zarr.json"
    doc = json.loads(m.read_text())
    doc["consolidated_metadata"]["metadata"]["cracker_box"]["attributes"]["offset_m"] = [0.1, 0.1, 0.1]
    m.write_text(json.dumps(doc))
    return {"store": s}


def p_fifo(out):
    s = _store(out)
    c = s / "cracker_box/fetch/q/c/0/0"
    c.unlink()
    os.mkfifo(c)
    return {"store": s}


def p_link_into_store(out):
    d = p_build_dir(out)
    (out / "link").symlink_to(d["store"] / "cracker_box")
    return {**d, "link": out / "link"}


def p_zip(tamper):
    def f(out):
        from ngdata.store import pack

        z = pack(out.parent / "tiny" / "dataset.zarr", out / "t.zip", mesh_check=False)
        if tamper == "bit":
            return {"store": tampered_zip(z, out / "bad.zip", "cracker_box/panda/q/c/0/0", mask=4)}
        if tamper == "extra":
            with zipfile.ZipFile(z, "a") as dst:
                dst.writestr("cracker_box/extra.txt", "hello")
            return {"store": z}
        return {"store": z}
    return f


def p_file(content: bytes, name="junk.zip"):
    def f(out):
        p = out / name
        p.write_bytes(content)
        return {"store": p}
    return f


def p_pack_existing(out):
    t = out / "taken.zip"
    t.write_bytes(b"a file someone keeps")
    return {"store": out.parent / "tiny" / "dataset.zarr", "target": t}


def p_pack_damaged(out):
    s = _store(out)
    (s / "cracker_box/barrett/contact_map/c/0/0").unlink()
    return {"store": s, "target": out / "d.zip"}


def p_build_dir(out):
    s = _store(out)
    return {"out": s.parent, "store": s}


def p_mesh(kind):
    def f(out):
        import trimesh

        p = out / f"{kind}.obj"
        if kind == "nan":
            p.write_text("v 0 0 0\nv 1 0 0\nv 0 nan 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
        elif kind == "faces":
            p.write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 99\nf 2 3 4\n")
        elif kind == "flat":
            p.write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0.1 0.1 0\nf 1 2 3\nf 2 4 3\n")
        elif kind == "empty":
            p.write_text("")
        elif kind == "text":
            p = out / "notes.stl"
            p.write_text("these are my notes, not a mesh\n" * 20)
        elif kind == "random":
            p = out / "random.ply"
            p.write_bytes(np.random.default_rng(0).bytes(4096))
        elif kind == "mm":
            p = out / "mm_box.stl"
            trimesh.creation.box((60.0, 60.0, 110.0)).export(p)
        elif kind == "overlap":
            a = trimesh.creation.box((0.1, 0.06, 0.04))
            b = trimesh.creation.box((0.06, 0.1, 0.04))
            b.apply_translation((0.02, 0.02, 0.0))
            p = out / "overlap.stl"
            trimesh.util.concatenate([a, b]).export(p)
        return {"mesh": p}
    return f


def p_missing(out):
    return {"store": out / "no_such.zarr", "mesh": out / "no_such.stl", "target": out / "x.zip"}


# ------------------------------------------------------------------------------------ the corpus
V = ["ngdata", "validate", "{store}", "--no-mesh-check"]
VM = ["ngdata", "validate", "{store}"]
I = ["ngdata", "info", "{store}"]  # noqa: E741 - info opens with verification, as training does
B = ["ngdata", "build", "out={out}", *TINY]

CASES = [
    # silently wrong before: now found, by validate (exit 1) and on open (exit 2)
    Case("deleted contact_map chunk", "silent", p_delete("cracker_box/panda/contact_map", "c/1/0"), V, 1,
         ["cracker_box/panda/contact_map: chunk c/1/0 is missing"]),
    Case("deleted contact_map chunk, opened", "silent", p_delete("cracker_box/panda/contact_map", "c/1/0"), I, 2,
         ["contact_map: chunk c/1/0 is missing", "damaged"]),
    Case("training on a store with a deleted contact_map chunk", "silent",
         p_delete("cracker_box/panda/contact_map", "c/1/0"),
         ["ngmodel", "train", "dataset={store}", "experiment=smoke", "out={store}.train"], 2,
         ["ngmodel train: error:", "contact_map: chunk c/1/0 is missing"]),
    Case("deleted cloud_points chunk", "silent", p_delete("cracker_box/fetch/cloud_points", "c/2/0/0"), V, 1,
         ["cloud_points: chunk c/2/0/0 is missing"]),
    Case("deleted object_points chunk", "silent", p_delete("cracker_box/object_points", "c/0/0"), I, 2,
         ["cracker_box/object_points: chunk c/0/0 is missing"]),
    Case("deleted scene_done chunk", "silent", p_delete("cracker_box/barrett/scene_done", "c/3"), V, 1,
         ["scene_done: chunk c/3 is missing"]),
    Case("flipped bit", "silent", p_flip, V, 1, ["cracker_box/panda/sdf_value: a chunk is damaged", "checksum"]),
    Case("truncated chunk", "silent", p_truncate, V, 1, ["cracker_box/fetch/cloud_points: a chunk is damaged"]),
    Case("swapped epsilon_l1 / volume_l1", "silent",
         p_swap("cracker_box/fetch/epsilon_l1", "cracker_box/fetch/volume_l1"), V, 1,
         ["cracker_box/fetch/epsilon_l1: contents differ from its recorded SHA-256"]),
    Case("swapped cloud_points / cloud_normals", "silent",
         p_swap("cracker_box/fetch/cloud_points", "cracker_box/fetch/cloud_normals"), V, 1,
         ["cracker_box/fetch/cloud_points: contents differ"]),
    Case("swapped contact maps of two hands", "silent",
         p_swap("cracker_box/fetch/contact_map", "cracker_box/panda/contact_map"), V, 1,
         ["cracker_box/fetch/contact_map: contents differ"]),
    Case("dtype edited to int64", "silent", p_meta("cracker_box/fetch/epsilon_l1", "data_type", "int64"), V, 1,
         ["cracker_box/fetch/epsilon_l1: dtype int64, the schema says float64"]),
    Case("shape edited", "silent", p_meta("cracker_box/fetch/q", "shape", [4, 3]), V, 1,
         ["cracker_box/fetch/q: shape (4, 3), the schema says (G, D)"]),
    Case("fill value edited", "silent", p_meta("cracker_box/fetch/cloud_labels", "fill_value", 0), V, 1,
         ["cloud_labels: fill value 0, the schema says -1"]),
    Case("checksum codec removed", "silent", p_meta("cracker_box/fetch/split", "codecs",
                                                    [{"name": "bytes", "configuration": {}}]), V, 1,
         ["cracker_box/fetch/split"]),
    Case("complete as the string 'false'", "silent", p_root_attr("complete", "false"), I, 2,
         ["root attribute complete is 'false' (str)"]),
    Case("complete as the string 'false', validated", "silent", p_root_attr("complete", "false"), V, 1,
         ["complete is 'false' (str)"]),
    Case("objects attribute edited", "silent", p_root_attr("objects", "cracker_box"), V, 1,
         ["root attribute objects is 'cracker_box'"]),
    Case("group zarr.json not JSON", "silent", p_text("cracker_box/panda/zarr.json", "{oops"), I, 2,
         ["cracker_box/panda: unreadable metadata"]),
    Case("array zarr.json not JSON", "silent", p_text("cracker_box/panda/T_base/zarr.json", "[]"), V, 1,
         ["cracker_box/panda/T_base: unreadable metadata"]),
    Case("root zarr.json not JSON", "silent", p_text("zarr.json", "not json"), I, 2, ["not a Zarr v3 store"]),
    Case("scaled T_base, digests re-recorded", "silent", p_values("panda", _scale_T), V, 1,
         ["cracker_box/panda/T_base: not a finite rigid transform (scenes [0])"]),
    Case("NaN in T_base, digests re-recorded", "silent", p_values("panda", _nan_T), V, 1,
         ["cracker_box/panda/T_base: not a finite rigid transform (scenes [2])"]),
    Case("zeroed contact map, digests re-recorded", "silent", p_values("fetch", _zero_contact), V, 1,
         ["cracker_box/fetch/contact_map: values outside [0, 1], or none above 0 (first in scene 1)"]),
    Case("cloud labels beyond the links", "silent", p_values("fetch", _wrong_labels), V, 1,
         ["cracker_box/fetch/cloud_labels: outside 0.."]),
    Case("epsilon_l1 above epsilon_linf", "silent", p_values("barrett", _eps_above_linf), V, 1,
         ["cracker_box/barrett/epsilon_l1: above epsilon_linf"]),
    Case("joint value beyond its limit", "silent", p_values("fetch", _q_beyond_limits), VM, 1,
         ["cracker_box/fetch/q: joint values outside the hand's limits"]),
    Case("cloud moved off its surfaces", "silent", p_values("barrett", _shift_cloud), VM, 1,
         ["cracker_box/barrett/cloud_points: scene 0", "off the surface"]),
    Case("SDF values of two scenes swapped", "silent", p_values("panda", _swap_scenes), VM, 1,
         ["cracker_box/panda/sdf_value: scene 0", "signs agree"]),
    Case("tampered zip, opened", "silent", p_zip("bit"), I, 2,
         ["differs from its manifest", "cracker_box/panda/q/c/0/0: SHA-256 differs"]),
    Case("tampered zip, validated", "silent", p_zip("bit"), V, 1, ["cracker_box/panda/q/c/0/0: SHA-256 differs"]),
    Case("file added to a zip", "silent", p_zip("extra"), V, 1, ["cracker_box/extra.txt: in the zip but not in"]),
    Case("schema from the future", "silent", p_root_attr("schema_version", "2.0.0"), I, 2,
         ["schema version 2.0.0 cannot be read"]),
    Case("schema before checksums", "silent", p_root_attr("schema_version", "1.0.0"), V, 1,
         ["predates chunk checksums"]),
    Case("a hand dropped from an object's hands", "silent", p_group_attr("cracker_box", "hands", ["fetch"]), V, 1,
         ["cracker_box: attributes", "differ from their recorded digest"]),
    Case("a hand listed twice", "silent", p_group_attr("cracker_box", "hands", ["fetch", "fetch", "panda", "barrett"]),
         V, 1, ["cracker_box: attribute hands", "differs from the root's"]),
    Case("link names swapped", "silent", p_group_attr("cracker_box/fetch", "link_names",
                                                      ["robot0:gripper_link", "robot0:l_gripper_finger_link",
                                                       "robot0:r_gripper_finger_link"]), V, 1,
         ["cracker_box/fetch: attributes"]),
    Case("root hands as a string", "silent", p_group_attr("", "hands", "fetch,panda"), V, 1,
         ["/: root attribute hands is 'fetch,panda'"]),
    Case("root seed edited", "silent", p_group_attr("", "seed", 7), V, 1, ["/: root attributes", "recorded digest"]),
    Case("offset_m edited", "silent", p_group_attr("cracker_box", "offset_m", [0.1, 0.1, 0.1]), V, 1,
         ["cracker_box: attributes", "recorded digest"]),
    Case("scale_m a string, opened", "traceback", p_group_attr("cracker_box", "scale_m", "abc"), I, 2,
         ["cracker_box: attribute scale_m is 'abc', expected a positive number"]),
    Case("dims with a string", "traceback", p_group_attr("cracker_box/fetch", "dims",
                                                         {"G": 4, "D": "abc", "P": 2048, "N": 4000, "M": 4000, "V": 12}),
         V, 1, ["cracker_box/fetch: attribute dims has {'D': 'abc'}"]),
    Case("an array replaced by a group", "traceback", p_array_as_group, V, 1,
         ["cracker_box/fetch/q: a group where the schema has an array"]),
    Case("schema_version not a version", "misleading", p_root_attr("schema_version", "1.1.0-hacked"), I, 2,
         ["schema_version is '1.1.0-hacked', not a version"]),
    Case("a chunk replaced by a link to another", "silent", p_symlink_chunk, I, 2,
         ["cracker_box/fetch/contact_map/c/1/0 is a symbolic link"]),
    Case("a stray file in the store", "silent", p_stray, V, 1, ["stray.bin: a file the schema does not know"]),
    Case("pack a store with a stray file", "damage", p_stray, ["ngdata", "pack", "{store}", "{target}"], 2,
         ["stray.bin: a file the schema does not know"], extra={"absent": "target"}),
    Case("big-endian codec, digests intact", "silent", p_meta("cracker_box/fetch/sdf_value", "codecs", [
        {"name": "bytes", "configuration": {"endian": "big"}},
        {"name": "zstd", "configuration": {"level": 0, "checksum": False}}, {"name": "crc32c"}]), V, 1,
         ["cracker_box/fetch/sdf_value: bytes codec endian 'big'"]),
    Case("training on a big-endian codec edit", "silent", p_meta("cracker_box/fetch/sdf_value", "codecs", [
        {"name": "bytes", "configuration": {"endian": "big"}},
        {"name": "zstd", "configuration": {"level": 0, "checksum": False}}, {"name": "crc32c"}]),
         ["ngmodel", "train", "dataset={store}", "experiment=smoke", "out={store}.train"], 2,
         ["ngmodel train: error:", "bytes codec endian 'big'"]),
    # data damaged before: now refused before anything is written
    Case("build with another seed into a complete store", "damage", p_build_dir, [*B, "seed=1"], 2,
         ["seed: 0 in the store, 1 in this build"], keep="store"),
    Case("build with other hands", "damage", p_build_dir,
         ["ngdata", "build", "out={out}", TINY[0], *TINY[2:], "hands=[fetch,panda]"], 2,
         ["holds hands ['fetch', 'panda', 'barrett']"], keep="store"),
    Case("build with another alpha", "damage", p_build_dir, [*B, "contact.alpha=0.02"], 2,
         ["contact.alpha: 0.05 in the store, 0.02 in this build"], keep="store"),
    Case("build with render.views=0", "damage", p_build_dir, [*B, "render.views=0"], 2,
         ["render.views=0: must be a whole number >= 1"], keep="store"),
    Case("build with an odd sdf.num_samples", "damage", p_build_dir, [*B, "sdf.num_samples=3999"], 2,
         ["sdf.num_samples=3999: must be even"], keep="store"),
    Case("build into a store whose hand group is gone", "damage",
         lambda out: (lambda d: (shutil.rmtree(d["store"] / "cracker_box/panda"), d)[1])(p_build_dir(out)),
         B, 2, ["lacks the arrays of hand(s) ['panda']"], keep="store"),
    Case("the consolidated metadata edited", "silent", p_consolidated, V, 1,
         ["cracker_box: the consolidated copy of its metadata in the root zarr.json differs"]),
    Case("a chunk replaced by a named pipe", "silent", p_fifo, V, 1, ["c/0/0 is not a regular file"]),
    Case("a chunk replaced by a named pipe, opened", "silent", p_fifo, I, 2, ["c/0/0 is not a regular file"]),
    Case("a shape edited to 10^8", "silent", p_meta("cracker_box/fetch/sim_success", "shape", [10**8]), I, 2,
         ["cracker_box/fetch/sim_success: shape (100000000,), the schema says (G,)"]),
    Case("sample out= through a link into a store", "damage", p_link_into_store,
         ["ngdata", "sample", "object=cracker_box", "hand=fetch", "n=2", "out={link}/run"], 2,
         ["inside the dataset store"], keep="store"),
    Case("sample into an earlier sample's out=", "damage",
         lambda out: (lambda d: {**d, "grasps": d["store"].parent / "work/grasps/cracker_box/fetch"})(p_build_dir(out)),
         ["ngdata", "sample", "object=cracker_box", "hand=panda", "n=2", "out={grasps}"], 2,
         ["holds the grasps of an earlier `ngdata sample`", "overwrite=true"], keep="grasps"),
    Case("build out= the store itself", "damage", p_build_dir, ["ngdata", "build", "out={store}", *TINY], 2,
         ["inside the dataset store"], keep="store"),
    Case("sample out= inside a store", "damage", p_build_dir,
         ["ngdata", "sample", "object=cracker_box", "hand=fetch", "n=2", "out={store}/cracker_box/run"], 2,
         ["inside the dataset store"], keep="store"),
    Case("train out= inside a store", "damage", p_build_dir,
         ["ngmodel", "train", "dataset={store}", "experiment=smoke", "out={store}/run"], 2,
         ["inside the dataset store"], keep="store"),
    Case("build.overwrite with render.size=1", "damage", p_build_dir, [*B, "render.size=1", "build.overwrite=true"],
         2, ["render.size=1: must be a whole number >= 8"], keep="store"),
    Case("build.overwrite whose data breaks an invariant", "damage", p_build_dir,
         [*B, "contact.alpha=1e-30", "build.overwrite=true"], 2,
         ["the built store does not validate", "contact_map"], extra={"previous": "store"}),
    Case("extend a store whose old object is damaged", "damage", p_bad_old_chunk,
         [*B[:3], "objects=[soup_can]", *TINY[1:]], 2, ["does not validate, so it is not extended"], keep="store"),
    Case("build with seed=-1", "traceback", p_build_dir, [*B, "seed=-1"], 2, ["seed=-1: must be a whole number >= 0"],
         keep="store"),
    Case("build with sampler.max_candidates=0", "misleading", p_build_dir, [*B, "sampler.max_candidates=0"], 2,
         ["sampler.max_candidates=0"], keep="store"),
    Case("a mesh in millimetres", "misleading", p_mesh("mm"),
         ["ngdata", "build", "out={mesh}.out", "objects=[{mesh}]", *TINY[1:]], 2,
         ["mm_box.stl", "object_unit=mm"]),
    Case("the same object twice", "misleading", p_missing,
         ["ngdata", "build", "out={store}.out", "objects=[cracker_box,003_cracker_box]"], 2,
         ["names the object 'cracker_box' a second time"]),
    Case("pack onto an existing file", "damage", p_pack_existing, ["ngdata", "pack", "{store}", "{target}"], 2,
         ["already exists; pass --overwrite"], keep="target"),
    Case("pack a damaged store", "damage", p_pack_damaged, ["ngdata", "pack", "{store}", "{target}"], 2,
         ["does not validate, so it is not packed", "chunk c/0/0 is missing"], extra={"absent": "target"}),
    Case("pack into the store itself", "damage", lambda out: (lambda s: {"store": s, "target": s / "p.zip"})(_store(out)),
         ["ngdata", "pack", "{store}", "{target}"], 2, ["inside the store"], keep="store"),
    Case("pack a missing store", "damage", p_missing, ["ngdata", "pack", "{store}", "{target}"], 2, ["no_such.zarr"]),
    # raw exceptions before: one line now
    Case("validate a text file", "traceback", p_file(b"hello\n" * 10, "notes.txt"), V, 2, ["notes.txt"]),
    Case("validate random bytes named .zip", "traceback", p_file(np.random.default_rng(1).bytes(999)), V, 2,
         ["junk.zip"]),
    Case("info on a missing store", "traceback", p_missing, I, 2, ["no_such.zarr"]),
    Case("build objects=[missing.stl]", "traceback", p_missing, ["ngdata", "build", "out={store}.out",
                                                                 "objects=[{mesh}]"], 2,
         ["no_such.stl", "does not exist"]),
    # misleading before
    Case("build objects=[my.stl] where it is not", "misleading", p_missing,
         ["ngdata", "build", "out={store}.out", "objects=[my_mug.stl]"], 2, ["my_mug.stl", "does not exist"]),
    # geometry that cannot be trusted
    Case("mesh with NaN vertices", "geometry", p_mesh("nan"), ["ngdata", "object", "{mesh}"], 2, ["nan.obj"]),
    Case("mesh with faces out of range", "geometry", p_mesh("faces"), ["ngdata", "object", "{mesh}"], 2,
         ["faces.obj"]),
    Case("flat mesh", "geometry", p_mesh("flat"), ["ngdata", "object", "{mesh}"], 2, ["flat.obj"]),
    Case("empty mesh file", "geometry", p_mesh("empty"), ["ngdata", "object", "{mesh}"], 2, ["empty.obj"]),
    Case("text named .stl", "geometry", p_mesh("text"), ["ngdata", "object", "{mesh}"], 2, ["notes.stl"]),
    Case("random bytes named .ply", "geometry", p_mesh("random"), ["ngdata", "object", "{mesh}"], 2,
         ["random.ply"]),
    Case("missing mesh file", "geometry", p_missing, ["ngdata", "object", "{mesh}"], 2, ["no_such.stl"]),
]


def _tree(path: Path) -> dict:
    """Every file under ``path`` and its SHA-256, but Hydra's own records of each run (``.hydra/<time>/``,
    ``cli.log``), which a refused Hydra command adds beside what it refused to touch."""
    path = Path(path)
    if path.is_file():
        return {"": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file() and ".hydra" not in p.parts and p.name != "cli.log"}


@pytest.fixture(scope="module")
def corpus_dir(tiny_store, tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    shutil.copytree(Path(tiny_store).parent, root / "tiny")
    return root


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_hostile_input(case: Case, corpus_dir: Path):
    out = corpus_dir / re.sub(r"[^A-Za-z0-9]+", "_", case.id)
    out.mkdir()
    names = case.prepare(out)
    keep = _tree(names[case.keep]) if case.keep else None
    argv = [a.format(**{k: str(v) for k, v in names.items()}) for a in case.argv]
    r = run_script(argv[0], *argv[1:], cwd=out)
    err = r.stderr
    assert "Traceback" not in err, err
    assert r.returncode == case.exit, f"exit {r.returncode}, expected {case.exit}\n{err}"
    error_lines = [ln for ln in err.splitlines() if " error: " in ln or "problem(s)" in ln]
    assert error_lines, err
    for w in case.words:
        assert w in error_lines[0] or w in err, f"{w!r} not in:\n{err}"
    if keep is not None:
        assert _tree(names[case.keep]) == keep, f"{case.keep} changed"
    if case.extra.get("previous"):  # an overwrite that failed: the old store is kept beside
        kept = Path(str(names[case.extra["previous"]]) + ".previous")
        assert _tree(kept) == _tree(corpus_dir / "tiny" / "dataset.zarr")
    if case.extra.get("absent"):
        assert not Path(names[case.extra["absent"]]).exists()
        assert not list(Path(names[case.extra["absent"]]).parent.glob("*.partial"))


def test_the_corpus_covers_every_class():
    kinds = {c.kind for c in CASES}
    assert kinds == {"silent", "damage", "traceback", "misleading", "geometry"}
    assert len({c.id for c in CASES}) == len(CASES)
