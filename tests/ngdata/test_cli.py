import json

import trimesh

from ngdata.cli import main
from tests.conftest import run_json, run_script


def test_hands_json_lists_all_five():
    """The installed script, as a pipe sees it: stdout is the one document, whatever the libraries print."""
    rows, proc = run_json("ngdata", "hands", "--json")
    assert [r["name"] for r in rows] == ["fetch", "panda", "barrett", "allegro", "human"]
    for r in rows:
        assert {"name", "dof", "joints", "links", "source", "license"} <= set(r)
        assert r["dof"] == len(r["joints"])


def test_object_json_and_png(tmp_path):
    png = tmp_path / "box.png"
    facts, _ = run_json("ngdata", "object", "pudding_box", "--json", "--png", str(png))
    assert facts["watertight"] and facts["deviation_m"]["max_m"] == 0.0
    assert png.stat().st_size > 1000


def test_hand_json_with_preset_and_png(tmp_path):
    png = tmp_path / "hand.png"
    facts, _ = run_json("ngdata", "hand", "barrett", "--q", "mid", "--json", "--png", str(png))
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
    rows, _ = run_json("ngdata", "objects", "--json")  # the same seven as JSON; --all: every YCB object
    assert len(rows) == 7 and all(r["paper"] for r in rows)
    rows, _ = run_json("ngdata", "objects", "--json", "--all")
    assert len(rows) > 7


def test_json_stdout_survives_noisy_libraries(capsys):
    """A library that prints to fd 1 (as Warp's init banner did) lands on stderr under --json."""
    import os

    from ngdata.jsonout import json_stdout

    with json_stdout() as emit:
        print("banner from Python")  # noqa: T201  (a library printing is what this test stands in for)
        os.write(1, b"banner from native code\n")
        emit({"ok": 1})
    out = capsys.readouterr()
    assert json.loads(out.out) == {"ok": 1} and "banner from Python" in out.err


def test_json_errors_leave_stdout_empty(tmp_path):
    """A bad input under --json: exit 2, one error line on stderr, nothing on stdout to mis-parse."""
    proc = run_script("ngdata", "object", "banana_split", "--json")
    assert proc.returncode == 2 and proc.stdout == ""
    assert "valid objects" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_script("ngdata", "info", str(tmp_path / "missing.zarr"), "--json")
    assert proc.returncode == 2 and proc.stdout == "" and "no such dataset store" in proc.stderr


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
    and exit code 2 (bad input, docs/errors.md), not a traceback."""
    from ngmodel.cli import main as ngmodel_main

    assert main(["build", "physics.controller=pid", f"out={tmp_path / 'store'}"]) == 2
    assert "ngdata build: error: physics.controller='pid'" in capsys.readouterr().err
    assert ngmodel_main(["pose", "pick.controller=torque", f"hydra.run.dir={tmp_path / 'log'}"]) == 2
    assert "ngmodel pose: error: pick.controller='torque'" in capsys.readouterr().err
