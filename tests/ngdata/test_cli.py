import json

import trimesh

from ngdata.cli import main


def test_hands_json_lists_all_five(capsys):
    assert main(["hands", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == ["fetch", "panda", "barrett", "allegro", "human"]
    for r in rows:
        assert {"name", "dof", "joints", "links", "source", "license"} <= set(r)
        assert r["dof"] == len(r["joints"])


def test_object_json_and_png(tmp_path, capsys):
    png = tmp_path / "box.png"
    assert main(["object", "pudding_box", "--json", "--png", str(png)]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["watertight"] and facts["deviation_m"]["max_m"] == 0.0
    assert png.stat().st_size > 1000


def test_hand_json_with_preset_and_png(tmp_path, capsys):
    png = tmp_path / "hand.png"
    assert main(["hand", "barrett", "--q", "mid", "--json", "--png", str(png)]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["dof"] == 7 and facts["watertight"] and png.exists()
    med, dist = facts["q"]["finger_1_med_joint"], facts["q"]["finger_1_dist_joint"]
    assert med < 0 and dist < 0  # half-way closed: both joints moved in the closing direction


def test_errors_exit_non_zero_with_a_message(tmp_path, capsys):
    assert main(["hand", "shadow"]) == 2
    assert "valid hands" in capsys.readouterr().err
    assert main(["object", "banana_split"]) == 2
    assert "valid objects" in capsys.readouterr().err
    assert main(["hand", "fetch", "--q", "0.2"]) == 2
    assert "robot0:r_gripper_finger_joint" in capsys.readouterr().err
    big = tmp_path / "big.stl"
    trimesh.creation.box(extents=[100, 100, 100]).export(big)
    assert main(["object", str(big)]) == 2
    assert "unit" in capsys.readouterr().err


def test_objects_lists_the_paper_seven(capsys):
    assert main(["objects"]) == 0
    out = capsys.readouterr().out
    assert "cracker_box" in out and "bleach_cleanser" in out
    assert main(["objects", "--json"]) == 0  # the same seven as JSON; --all: every YCB object
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == 7 and all(r["paper"] for r in rows)
    assert main(["objects", "--json", "--all"]) == 0
    assert len(json.loads(capsys.readouterr().out)) > 7


def test_demo_writes_facts_and_pictures(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", f"out={out}", "objects=[pudding_box]", "hands=[fetch]", "image_size=96",
                 "grasp_object=pudding_box", "grasp_n=2", "grasp_max_candidates=256"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["objects"]) == ["pudding_box"] and list(summary["hands"]) == ["fetch"]
    assert (out / "hands" / "fetch_closed.png").exists() and (out / "index.html").exists()
    assert summary["grasps"]["fetch"]["selected"] == 2 and (out / "grasps" / "fetch" / "sheet.png").exists()
    assert "grasps/fetch/sheet.png" in (out / "index.html").read_text()


def test_a_bad_setting_is_one_clear_line_from_the_hydra_apps(tmp_path, capsys):
    """ngdata build and ngmodel pose report a setting the schema cannot check with one error line
    and exit code 3, not a traceback."""
    from ngmodel.cli import main as ngmodel_main

    assert main(["build", "physics.controller=pid", f"out={tmp_path / 'store'}"]) == 3
    assert "ngdata build: error: physics.controller='pid'" in capsys.readouterr().err
    assert ngmodel_main(["pose", "pick.controller=torque"]) == 3
    assert "ngmodel pose: error: pick.controller='torque'" in capsys.readouterr().err
