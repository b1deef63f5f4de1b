"""The dataset store: build, read, validate, pack, resume (on a tiny build made once per session)."""

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zarr

from ngdata.errors import NgDataError, UnknownNameError
from ngdata.schema import HAND_SPECS
from ngdata.store import StoreError, info, open_dataset, pack, validate
from tests.conftest import tampered_zip, tiny_plan


def _copy(store, tmp_path) -> Path:
    dst = tmp_path / "copy.zarr"
    shutil.copytree(store, dst)
    return dst


def test_tiny_build_is_valid_and_described(tiny_store):
    assert validate(tiny_store) == []
    d = info(tiny_store)
    assert d["complete"] and d["scenes"] == 12
    assert d["per_split"] == {"train": 9, "test": 3, "unused": 0}
    assert set(d["objects"]["cracker_box"]["hands"]) == {"fetch", "panda", "barrett"}
    card = open_dataset(tiny_store).card()
    assert "CC BY 4.0" in card and "BSD-2-Clause" in card and "| cracker_box | barrett |" in card


def test_reader_gives_consistent_typed_arrays(tiny_store):
    ds = open_dataset(tiny_store)
    obj = ds.object("cracker_box")
    P = len(obj.points)
    assert obj.points.shape == (P, 3) and P == 2048
    assert np.linalg.norm(obj.points, axis=1).max() < 1.0  # normalised into the unit sphere
    h = obj.hand("barrett")
    assert h.T_base.shape == (4, 4, 4) and h.q.shape == (4, len(h.joint_names)) == (4, 7)
    xyz, val = h.sdf(0)
    assert xyz.shape == (4000, 3) and val.shape == (4000, 2)
    # stored SDF values are the mesh distances in normalised units: recompute a few
    from ngdata.hands import load_hand
    from ngdata.objects import load_object
    from ngdata.sdf import SignedDistance

    mesh, hand = load_object("cracker_box"), load_hand("barrett")
    x_m = obj.to_metres(xyz[:300])
    np.testing.assert_allclose(val[:300, 0], mesh.signed_distance(x_m) / obj.scale_m, atol=1e-4)
    hm = hand.mesh(h.T_base[0], h.q[0])
    np.testing.assert_allclose(val[:300, 1], SignedDistance(hm.vertices, hm.faces, sign="winding")(x_m) / obj.scale_m, atol=1e-4)
    pts, nrm, lab = h.cloud(0)
    assert len(pts) == h.array("cloud_count", 0) and set(np.unique(lab)) >= {0, 1}
    assert lab.max() <= len(h.link_names)
    cm = h.contact_maps
    assert cm.shape == (4, P) and 0 <= cm.min() and cm.max() <= 1 and cm.max() > 0.9  # the fingers touch
    assert sorted(ds.scenes("cracker_box", "test")) == sorted(
        [(hn, int(obj.hand(hn).split_indices("test")[0])) for hn in obj.hands])


def test_unknown_names_list_what_is_there(tiny_store):
    ds = open_dataset(tiny_store)
    with pytest.raises(UnknownNameError, match="cracker_box"):
        ds.object("soup_can")
    with pytest.raises(UnknownNameError, match="fetch, panda, barrett"):
        ds.object("cracker_box").hand("allegro")


def test_torch_dataset_gives_balanced_subsamples(tiny_store):
    from ngdata.torch_data import GraspScenes

    data = GraspScenes(tiny_store, "cracker_box", "train", samples=1000)
    assert len(data) == 9
    item = data[0]
    assert item["xyz"].shape == (1000, 3) and item["sdf"].shape == (1000, 2)
    inside = (item["sdf"] < 0).any(dim=1)
    assert inside[:500].all() and not inside[500:].any()
    data.set_epoch(1)
    assert not np.array_equal(data[0]["xyz"].numpy(), item["xyz"].numpy())


def test_validate_names_the_broken_array(tiny_store, tmp_path):
    bad = _copy(tiny_store, tmp_path)
    arr = zarr.open_group(str(bad), mode="r+", use_consolidated=False)["cracker_box/panda/contact_map"]
    arr[1] = arr[1] + 2.0  # outside [0, 1]
    problems = validate(bad, mesh_check=False)
    assert problems and problems[0].startswith("cracker_box/panda/contact_map")


def test_validate_catches_wrong_sdf_signs(tiny_store, tmp_path):
    bad = _copy(tiny_store, tmp_path)
    g = zarr.open_group(str(bad), mode="r+", use_consolidated=False)["cracker_box/fetch"]
    v = g["sdf_value"][0]
    g["sdf_value"][0] = v[:, ::-1]  # columns swapped: still inside-then-outside, signs disagree with the meshes
    from ngdata.schema import digest

    g.attrs["sha256"] = {**g.attrs["sha256"], **{n: digest(g[n]) for n in HAND_SPECS}}  # even re-recorded
    problems = validate(bad)
    assert any(p.startswith("cracker_box/fetch/sdf_value") and "signs" in p for p in problems)


def test_foreign_incomplete_and_newer_stores_are_refused(tiny_store, tmp_path):
    with pytest.raises(StoreError, match="no such dataset store"):
        open_dataset(tmp_path / "nothing.zarr")
    foreign = tmp_path / "foreign.zarr"
    zarr.open_group(str(foreign), mode="w").attrs["schema"] = "something.else"
    with pytest.raises(StoreError, match="not an ngdata dataset"):
        open_dataset(foreign)
    newer = _copy(tiny_store, tmp_path)
    root = zarr.open_group(str(newer), mode="r+", use_consolidated=False)
    root.attrs["schema_version"] = "2.0.0"
    zarr.consolidate_metadata(str(newer))
    with pytest.raises(StoreError, match="schema version 2.0.0"):
        open_dataset(newer)
    root.attrs.update({"schema_version": "1.1.0", "complete": False})
    zarr.consolidate_metadata(str(newer))
    with pytest.raises(StoreError, match="did not finish"):
        open_dataset(newer)
    assert validate(newer, mesh_check=False)[0].startswith("/: root attribute complete")


def test_pack_writes_a_zip_that_reads_and_validates(tiny_store, tmp_path):
    z = pack(tiny_store, tmp_path / "tiny.zip")
    assert validate(z, mesh_check=False) == []
    a = open_dataset(z).object("cracker_box").hand("fetch").contact_maps
    b = open_dataset(tiny_store).object("cracker_box").hand("fetch").contact_maps
    np.testing.assert_array_equal(a, b)
    # tamper with one chunk: the manifest catches it
    tampered = tampered_zip(z, tmp_path / "tampered.zip", "cracker_box/fetch/contact_map/c/0/0")
    problems = validate(tampered)
    assert problems and problems[0].startswith("cracker_box/fetch/contact_map/c/0") and "SHA-256" in problems[0]


def test_resumed_build_equals_the_uninterrupted_one(tiny_store, tmp_path):
    """Kill a build mid-way (simulated: a scene half-written, others not started); re-run; compare."""
    from ngdata.build import run_build

    out = tmp_path / "resumed"
    shutil.copytree(Path(tiny_store).parent, out)
    store = out / "dataset.zarr"
    root = zarr.open_group(str(store), mode="r+", use_consolidated=False)
    root.attrs["complete"] = False
    g = root["cracker_box/panda"]
    g["scene_done"][2:] = False
    g["sdf_value"][2] = np.zeros_like(g["sdf_value"][2])  # half-written scene 2
    g["contact_map"][3] = np.zeros_like(g["contact_map"][3])
    shutil.rmtree(store / "cracker_box/fetch")  # a hand whose arrays were never written...
    shutil.rmtree(out / "work/grasps/cracker_box/fetch")  # ...nor its grasps
    with pytest.raises(StoreError):
        open_dataset(store)
    plan = tiny_plan(out)
    # the object group exists without the fetch group: the layout refuses rather than guess
    with pytest.raises(NgDataError):
        run_build(plan, show_progress=False)
    shutil.rmtree(store / "cracker_box")
    summary = run_build(plan, show_progress=False)
    assert summary["scenes_built_now"] == 12
    a, b = open_dataset(store), open_dataset(tiny_store)
    for hn in ("fetch", "panda", "barrett"):
        for name in HAND_SPECS:
            x, y = a.object("cracker_box").hand(hn).array(name), b.object("cracker_box").hand(hn).array(name)
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), f"{hn}/{name} differs after resume"


def test_resume_rebuilds_only_unfinished_scenes(tiny_store, tmp_path):
    from ngdata.build import run_build

    out = tmp_path / "partial"
    shutil.copytree(Path(tiny_store).parent, out)
    root = zarr.open_group(str(out / "dataset.zarr"), mode="r+", use_consolidated=False)
    root.attrs["complete"] = False
    g = root["cracker_box/barrett"]
    g["scene_done"][1] = False
    g["sdf_xyz"][1] = np.zeros_like(g["sdf_xyz"][1])
    summary = run_build(tiny_plan(out), show_progress=False)
    assert summary["scenes_built_now"] == 1
    a = open_dataset(out / "dataset.zarr").object("cracker_box").hand("barrett").sdf(1)[0]
    np.testing.assert_array_equal(a, open_dataset(tiny_store).object("cracker_box").hand("barrett").sdf(1)[0])


def test_other_settings_are_refused_on_resume(tiny_store, tmp_path):
    from ngdata.build import run_build

    out = tmp_path / "other"
    shutil.copytree(Path(tiny_store).parent, out)
    plan = tiny_plan(out)
    plan.contact.alpha = 0.02
    with pytest.raises(NgDataError, match="built with other settings"):
        run_build(plan, show_progress=False)


def test_bad_plans_are_clear_errors(tmp_path):
    from ngdata.build import run_build

    with pytest.raises(UnknownNameError, match="valid hands"):
        run_build(tiny_plan(tmp_path, hands=("fetch", "robotiq")), show_progress=False)
    plan = tiny_plan(tmp_path)
    plan.test_per_hand = 4
    with pytest.raises(NgDataError, match="exceeds grasps_per_hand"):
        run_build(plan, show_progress=False)


def test_cli_info_validate_pack(tiny_store, tmp_path, capsys):
    from ngdata.cli import main
    from tests.conftest import run_json

    doc, _ = run_json("ngdata", "info", tiny_store, "--json")  # the installed script, stdout parsed
    assert doc["scenes"] == 12
    assert main(["validate", tiny_store, "--no-mesh-check"]) == 0
    assert main(["pack", tiny_store, str(tmp_path / "t.zip")]) == 0
    assert main(["validate", str(tmp_path / "missing.zarr")]) == 2  # bad input
    assert "no such dataset store" in capsys.readouterr().err


def test_store_records_the_object_only_normalisation(tiny_store):
    """Every store of an object gets the same scale: the one from its vertices alone, recorded with
    the count of hand points it leaves outside the unit sphere."""
    from ngdata.contact import object_normalisation
    from ngdata.store import open_dataset

    o = open_dataset(tiny_store).object("cracker_box")
    offset, scale = object_normalisation(o.load_object().mesh.vertices)
    assert o.scale_m == pytest.approx(scale) and np.allclose(o.offset_m, offset)
    n = o.normalisation
    assert n["rule"] == "object" and n["radius_factor"] == 3.0
    assert 0 <= n["hand_points_outside"] < n["hand_points"]
    assert open_dataset(tiny_store).attrs["data_version"] >= 16


def test_a_store_from_before_the_rule_reads_as_scene_normalised(tiny_store):
    from ngdata.store import ObjectData, open_dataset

    o = open_dataset(tiny_store).object("cracker_box")

    class OldGroup:  # the attrs of a data-version-15 object group: no normalisation record
        attrs = {k: v for k, v in o.attrs.items() if k != "normalisation"}

    assert ObjectData(OldGroup(), "cracker_box").normalisation["rule"] == "scene"


def test_unknown_normalisation_is_a_clear_error(tmp_path):
    from ngdata.build import run_build

    plan = tiny_plan(tmp_path)
    plan.normalisation = "bbox"
    with pytest.raises(NgDataError, match="normalisation='bbox': use object or scene"):
        run_build(plan, show_progress=False)


# ------------------------------------------------------------------------------------------ integrity
def _tree(path) -> dict:
    """Every file of a folder, relative path -> SHA-256 (a store byte for byte)."""
    import hashlib

    path = Path(path)
    return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("array", ["cracker_box/panda/contact_map", "cracker_box/fetch/cloud_points",
                                   "cracker_box/object_points"])
def test_a_deleted_chunk_is_found_not_read_as_zeros(tiny_store, tmp_path, array):
    bad = _copy(tiny_store, tmp_path)
    chunk = next(p for p in sorted((bad / array / "c").rglob("*")) if p.is_file())
    chunk.unlink()
    problems = validate(bad, mesh_check=False)
    assert problems and problems[0].startswith(f"{array}: chunk") and "missing" in problems[0]
    with pytest.raises(StoreError, match=f"{array}: chunk .* is missing"):
        open_dataset(bad)  # training and evaluation open the store this way: they refuse it too


def test_a_flipped_bit_fails_its_checksum_on_every_read(tiny_store, tmp_path):
    bad = _copy(tiny_store, tmp_path)
    chunk = bad / "cracker_box/barrett/contact_map/c/2/0"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x10
    chunk.write_bytes(bytes(data))
    problems = validate(bad, mesh_check=False)
    assert any(p.startswith("cracker_box/barrett/contact_map: a chunk is damaged") for p in problems)
    h = open_dataset(bad).object("cracker_box").hand("barrett")
    np.testing.assert_array_equal(h.array("contact_map", 1),
                                  open_dataset(tiny_store).object("cracker_box").hand("barrett").array("contact_map", 1))
    with pytest.raises(StoreError, match="cracker_box/barrett/contact_map: a chunk is damaged"):
        h.array("contact_map", 2)
    chunk.write_bytes(bytes(data[: len(data) // 3]))  # truncated
    with pytest.raises(StoreError, match="a chunk is damaged"):
        h.array("contact_map", 2)


@pytest.mark.parametrize("a,b,words", [
    ("cracker_box/fetch/epsilon_l1", "cracker_box/fetch/volume_l1", "recorded SHA-256"),
    ("cracker_box/fetch/cloud_points", "cracker_box/fetch/cloud_normals", "not unit vectors"),
])
def test_swapped_arrays_are_caught(tiny_store, tmp_path, a, b, words):
    bad = _copy(tiny_store, tmp_path)
    tmp = bad / "swap"
    (bad / a / "c").rename(tmp)
    (bad / b / "c").rename(bad / a / "c")
    tmp.rename(bad / b / "c")
    problems = validate(bad, mesh_check=False)
    assert any(p.startswith(a) and "SHA-256" in p for p in problems)
    assert any(words in p for p in problems)


def test_schema_edits_are_caught(tiny_store, tmp_path):
    import json

    bad = _copy(tiny_store, tmp_path)
    meta = bad / "cracker_box/fetch/epsilon_l1/zarr.json"
    doc = json.loads(meta.read_text())
    doc["data_type"] = "int64"
    meta.write_text(json.dumps(doc))
    assert "cracker_box/fetch/epsilon_l1: dtype int64, the schema says float64" in validate(bad, mesh_check=False)
    doc = json.loads((bad / "cracker_box/fetch/split/zarr.json").read_text())
    doc["fill_value"] = 7
    (bad / "cracker_box/fetch/split/zarr.json").write_text(json.dumps(doc))
    assert any("split: fill value 7" in p for p in validate(bad, mesh_check=False))
    (bad / "cracker_box/panda/zarr.json").write_text("{not json")
    problems = validate(bad, mesh_check=False)
    assert any(p.startswith("cracker_box/panda: unreadable metadata") for p in problems)
    with pytest.raises(StoreError, match="cracker_box/panda: unreadable metadata"):
        open_dataset(bad)


def test_complete_must_be_the_json_true(tiny_store, tmp_path):
    bad = _copy(tiny_store, tmp_path)
    root = zarr.open_group(str(bad), mode="r+", use_consolidated=False)
    root.attrs["complete"] = "false"
    with pytest.raises(StoreError, match="complete is 'false' \\(str\\)"):
        open_dataset(bad)
    assert "root attribute complete is 'false' (str)" in validate(bad, mesh_check=False)[0]


def test_edited_values_break_invariants(tiny_store, tmp_path):
    bad = _copy(tiny_store, tmp_path)
    g = zarr.open_group(str(bad), mode="r+", use_consolidated=False)["cracker_box/panda"]
    T = g["T_base"][...]
    T[1, :3, :3] *= 1.5  # scaled
    g["T_base"][...] = T
    n = g["cloud_normals"][0]
    g["cloud_normals"][0] = n * 2
    problems = validate(bad, mesh_check=False)
    assert any(p.startswith("cracker_box/panda/T_base: not a finite rigid transform (scenes [1])") for p in problems)
    assert any(p.startswith("cracker_box/panda/cloud_normals: not unit vectors") for p in problems)


def test_open_dataset_verifies_a_packed_zip(tiny_store, tmp_path, caplog):
    import logging

    z = pack(tiny_store, tmp_path / "tiny.zip", mesh_check=False)
    tampered = tampered_zip(z, tmp_path / "tampered.zip", "cracker_box/fetch/epsilon_l1/c/0")
    with pytest.raises(StoreError, match="differs from its manifest .*epsilon_l1/c/0"):
        open_dataset(tampered)
    with caplog.at_level(logging.INFO, logger="ngdata.store"):
        open_dataset(tampered, verify=False)
    assert "without verifying" in caplog.text


def test_pack_refuses_damage_existing_targets_and_cleans_up(tiny_store, tmp_path, monkeypatch):
    bad = _copy(tiny_store, tmp_path)
    (bad / "cracker_box/fetch/contact_map/c/1/0").unlink()
    with pytest.raises(StoreError, match="does not validate, so it is not packed"):
        pack(bad, tmp_path / "bad.zip", mesh_check=False)
    assert not (tmp_path / "bad.zip").exists()
    target = tmp_path / "taken.zip"
    target.write_bytes(b"someone's file")
    with pytest.raises(StoreError, match="already exists; pass --overwrite"):
        pack(tiny_store, target, mesh_check=False)
    assert target.read_bytes() == b"someone's file"
    with pytest.raises(StoreError, match="inside the store"):
        pack(tiny_store, Path(tiny_store) / "x.zip", mesh_check=False)

    def fail(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(zipfile.ZipFile, "writestr", fail)
    with pytest.raises(StoreError, match="taken.zip: cannot be written \\(No space left on device\\)"):
        pack(tiny_store, target, overwrite=True, mesh_check=False)
    assert target.read_bytes() == b"someone's file"  # not replaced, and no partial file left beside it
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_file()) == ["taken.zip"]
    monkeypatch.undo()
    pack(tiny_store, target, overwrite=True, mesh_check=False)
    assert validate(target, mesh_check=False) == []


def test_refused_builds_leave_the_store_byte_identical(tiny_store, tmp_path):
    from ngdata.build import run_build

    out = tmp_path / "kept"
    shutil.copytree(Path(tiny_store).parent, out)
    before = _tree(out / "dataset.zarr")
    plan = tiny_plan(out)
    plan.seed = 1
    with pytest.raises(StoreError, match="seed: 0 in the store, 1 in this build"):
        run_build(plan, show_progress=False)
    with pytest.raises(StoreError, match="holds hands"):
        run_build(tiny_plan(out, hands=("fetch", "panda")), show_progress=False)
    summary = run_build(tiny_plan(out), show_progress=False)  # complete, nothing to do: not rewritten
    assert summary["scenes_built_now"] == 0
    assert _tree(out / "dataset.zarr") == before
    assert validate(out / "dataset.zarr", mesh_check=False) == []


def test_a_build_with_more_objects_extends_the_store(tiny_store, tmp_path):
    """Same settings, a mesh file as a second object: the store gains it; the first object's bytes
    are unchanged; the store validates (its index and card list both)."""
    import trimesh

    from ngdata.build import run_build

    out = tmp_path / "extended"
    shutil.copytree(Path(tiny_store).parent, out)
    before = _tree(out / "dataset.zarr/cracker_box")
    box = tmp_path / "meshes" / "tea_tin.stl"
    box.parent.mkdir()
    trimesh.creation.box((0.06, 0.06, 0.11)).export(box)
    plan = tiny_plan(out)
    plan.objects = [str(box)]
    summary = run_build(plan, show_progress=False)
    assert summary["scenes_built_now"] == 12
    ds = open_dataset(out / "dataset.zarr")
    assert ds.objects == ["cracker_box", "tea_tin"]
    assert ds.object("tea_tin").attrs["source"] == str(box)
    assert _tree(out / "dataset.zarr/cracker_box") == before
    assert "| tea_tin | fetch |" in ds.card() and "| cracker_box | fetch |" in ds.card()
    assert validate(out / "dataset.zarr") == []
    box.write_bytes(box.read_bytes().replace(b"\x00\x00", b"\x00\x01", 1))  # another mesh, same label
    with pytest.raises(StoreError, match="object 'tea_tin' there came from"):
        run_build(plan, show_progress=False)


@pytest.mark.parametrize("key,value,words", [
    ("render.views", 0, "render.views=0: must be a whole number >= 1"),
    ("sdf.num_samples", 3999, "sdf.num_samples=3999: must be even"),
    ("render.fov_deg", 200.0, "render.fov_deg=200.0"),
    ("contact.alpha", -1.0, "contact.alpha=-1.0: must be a positive number"),
])
def test_bad_settings_are_refused_before_any_work(tmp_path, key, value, words):
    from ngdata.build import run_build

    plan = tiny_plan(tmp_path / "out")
    group, name = key.split(".")
    setattr(getattr(plan, group), name, value)
    with pytest.raises(NgDataError, match=words.replace("(", "\\(").replace(")", "\\)")):
        run_build(plan, show_progress=False)
    assert not (tmp_path / "out").exists()


def test_missing_mesh_files_and_label_clashes_are_refused(tmp_path):
    from ngdata.build import object_sources

    with pytest.raises(NgDataError, match="mesh file 'nope/my.stl' does not exist"):
        object_sources(["nope/my.stl"])
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    for d in ("a", "b"):
        (tmp_path / d / "cup.stl").write_bytes(b"solid x\nendsolid x\n")
    with pytest.raises(NgDataError, match="both have the label 'cup'"):
        object_sources([str(tmp_path / "a/cup.stl"), str(tmp_path / "b/cup.stl")])
    assert object_sources(["cracker_box"])["cracker_box"]["source"] == "ycb:003_cracker_box"


def test_the_format_doc_tables_come_from_the_schema():
    from ngdata.schema import HAND_SPECS, OBJECT_SPECS, markdown_table

    doc = (Path(__file__).parents[2] / "docs" / "dataset_format.md").read_text()
    assert markdown_table(OBJECT_SPECS) in doc and markdown_table(HAND_SPECS) in doc


def test_a_second_build_into_the_same_out_is_refused_while_one_runs(tmp_path):
    from ngdata.build import build_lock, run_build

    out = tmp_path / "busy"
    with build_lock(out):
        with pytest.raises(NgDataError, match="another `ngdata build` is running into this folder"):
            run_build(tiny_plan(out), show_progress=False)
    assert not (out / "dataset.zarr").exists()


def test_editing_refuses_damaged_or_missing_stores(tiny_store, tmp_path):
    from ngdata.store import editing

    with pytest.raises(StoreError, match="no such dataset store"):
        with editing(tmp_path / "nowhere.zarr"):
            pass
    bad = _copy(tiny_store, tmp_path)
    c = bad / "cracker_box/panda/contact_map/c/1/0"
    c.write_bytes(c.read_bytes()[:40])
    before = _tree(bad)
    with pytest.raises(StoreError, match="does not validate, so it is not edited"):
        with editing(bad) as root:
            root["cracker_box/panda"].attrs["note"] = 1
    assert _tree(bad) == before
    good = _copy(tiny_store, tmp_path / "g")
    with pytest.raises(RuntimeError, match="changed my mind"):  # an error inside: no digests recorded
        with editing(good) as root:
            root["cracker_box/fetch/sim_success"][0] = not root["cracker_box/fetch/sim_success"][0]
            raise RuntimeError("changed my mind")
    assert any("sim_success: contents differ" in p for p in validate(good, mesh_check=False))
