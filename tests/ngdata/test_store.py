"""The dataset store: build, read, validate, pack, resume (on a tiny build made once per session)."""

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zarr

from ngdata.errors import NgDataError, UnknownNameError
from ngdata.store import HAND_ARRAYS, StoreError, info, open_dataset, pack, validate
from tests.conftest import tiny_plan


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
    root.attrs.update({"schema_version": "1.0.0", "complete": False})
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
    tampered = tmp_path / "tampered.zip"
    with zipfile.ZipFile(z) as src, zipfile.ZipFile(tampered, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename.startswith("cracker_box/fetch/contact_map/c/0"):
                data = data[:-1] + bytes([data[-1] ^ 1])
            dst.writestr(item, data)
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
        for name in HAND_ARRAYS:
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
    assert main(["validate", str(tmp_path / "missing.zarr")]) == 1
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
