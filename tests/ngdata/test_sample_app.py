import json

import numpy as np
import pytest

from ngdata.cli import main
from ngdata.errors import NgDataError
from ngdata.hands import load_hand
from ngdata.objects import load_object
from ngdata.physics import PhysicsSettings, grasp_simulator
from ngdata.sample_app import format_summary, read_grasps, run_sample
from ngdata.sampler import SamplerSettings, evaluate, exact_check_hand

SMALL = SamplerSettings(max_candidates=512, batch=128, accept_factor=3)


def test_run_sample_writes_grasps_and_summary(tmp_path):
    s = run_sample("pudding_box", "panda", 4, 7, tmp_path / "a", SMALL, PhysicsSettings(duration_s=0.3), sheet=True)
    for key in ("candidates", "accepted", "selected", "epsilon_median", "sim_success_rate", "seconds"):
        assert key in s
    assert s["selected"] == 4 and json.loads((tmp_path / "a" / "summary.json").read_text())["selected"] == 4
    g = read_grasps(tmp_path / "a" / "grasps.zarr")
    assert g["T_base"].shape == (4, 4, 4) and g["q"].shape == (4, 1)
    assert g["sim_displacement_m"].shape == (4, 6) and g["sim_success"].dtype == bool
    assert (g["epsilon_l1"] > 0).all() and (g["epsilon_linf"] >= g["epsilon_l1"] - 1e-9).all()
    assert g["attrs"]["seed"] == 7 and g["attrs"]["hand"] == "panda"
    assert (tmp_path / "a" / "sheet.png").stat().st_size > 1000
    # selection prefers squeeze-balanced grasps: as many of the selected as there are accepted ones
    assert g["squeeze_balanced"].dtype == bool and g["squeeze_balanced"].shape == (4,)
    assert s["balanced_selected"] == pytest.approx(min(1.0, s["balanced_accepted"] * s["accepted"] / 4))
    # the same seed gives the same grasps
    run_sample("pudding_box", "panda", 4, 7, tmp_path / "b", SMALL, PhysicsSettings(enabled=False), sheet=False)
    g2 = read_grasps(tmp_path / "b" / "grasps.zarr")
    np.testing.assert_array_equal(g["T_base"], g2["T_base"])
    np.testing.assert_array_equal(g["q"], g2["q"])


def test_sampling_goes_on_until_enough_grasps_pass_the_squeeze_test(tmp_path):
    """balanced_factor: the accept target alone stops at 3 x 2 accepted; asking for 3 x 2 balanced
    grasps samples on (same seed, so the same first grasps) until that many pass or the budget ends."""
    plain = {"human": 1.0}  # no quality preference
    off = SamplerSettings(max_candidates=2048, batch=128, accept_factor=3, balanced_factor=0.0, quality_share=plain)
    on = SamplerSettings(max_candidates=2048, batch=128, accept_factor=3, balanced_factor=3.0, quality_share=plain)
    a = run_sample("cracker_box", "human", 2, 3, tmp_path / "off", off, PhysicsSettings(enabled=False), sheet=False)
    b = run_sample("cracker_box", "human", 2, 3, tmp_path / "on", on, PhysicsSettings(enabled=False), sheet=False)
    n_bal_a = round(a["balanced_accepted"] * a["accepted"])
    n_bal_b = round(b["balanced_accepted"] * b["accepted"])
    assert n_bal_a < 6  # the premise: the accept target alone leaves too few balanced grasps
    assert b["candidates"] > a["candidates"] and (n_bal_b >= 6 or b["candidates"] == 2048)
    assert b["accepted"] >= a["accepted"] and b["balanced_selected"] == 1.0 and n_bal_b > n_bal_a
    with pytest.raises(NgDataError, match="balanced_factor"):
        run_sample("cracker_box", "human", 2, 3, tmp_path / "bad", SamplerSettings(balanced_factor=-1),
                   PhysicsSettings(enabled=False), sheet=False)
    # a quality share of 1/2 at half the factor asks for as many balanced grasps (the same stop, the
    # same candidates), and selects the better half of them by epsilon
    half = SamplerSettings(max_candidates=2048, batch=128, accept_factor=3, balanced_factor=1.5,
                           quality_share={"human": 0.5})
    c = run_sample("cracker_box", "human", 2, 3, tmp_path / "half", half, PhysicsSettings(enabled=False), sheet=False)
    assert c["candidates"] == b["candidates"] and c["quality_share"] == 0.5
    if n_bal_b >= 4:  # two of the better half to pick from
        assert c["top_quality_selected"] == 1.0
    with pytest.raises(NgDataError, match="quality_share.human"):
        run_sample("cracker_box", "human", 2, 3, tmp_path / "bad", SamplerSettings(quality_share={"human": 0.0}),
                   PhysicsSettings(enabled=False), sheet=False)


def test_selection_tiers_put_the_best_balanced_grasps_first():
    from ngdata.sample_app import selection_tiers

    balanced = np.array([True, True, False, True, True, False])
    eps = np.array([0.1, 0.5, 0.9, 0.3, 0.2, 0.05])
    np.testing.assert_array_equal(selection_tiers(balanced, eps, 0.5), [1, 0, 2, 0, 1, 2])  # not the unbalanced 0.9
    np.testing.assert_array_equal(selection_tiers(balanced, eps, 1.0), [0, 0, 2, 0, 0, 2])
    np.testing.assert_array_equal(selection_tiers(np.zeros(3, bool), eps[:3], 0.5), [2, 2, 2])


def test_zero_accepted_is_a_clear_error_with_a_summary(tmp_path):
    import trimesh

    big = tmp_path / "crate.stl"
    trimesh.creation.box(extents=[0.6, 0.6, 0.6]).export(big)
    settings = SamplerSettings(max_candidates=128, batch=128)
    with pytest.raises(NgDataError, match="0 accepted after 128 candidates"):
        run_sample(str(big), "panda", 5, 0, tmp_path / "out", settings, PhysicsSettings(enabled=False))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["accepted"] == 0 and summary["rejected"]["too_few_contacts"] > 0


def test_asking_for_more_than_accepted_keeps_what_was_found(tmp_path, caplog):
    s = run_sample("gelatin_box", "panda", 500, 1, tmp_path, SamplerSettings(max_candidates=256, batch=128),
                   PhysicsSettings(enabled=False), sheet=False)
    assert 0 < s["selected"] == s["accepted"] < 500
    assert "only" in caplog.text and "keeping" in caplog.text


def test_cli_sample_and_grasp_sheet(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = main(["sample", "object=potted_meat_can", "hand=fetch", "n=3", "seed=0", f"out={out}",
               "sampler.max_candidates=256", "sampler.batch=128", "physics.duration_s=0.2", "sheet=false"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "fetch on potted_meat_can" in text and "accepted" in text
    assert main(["grasp-sheet", str(out), "--index", "0", "--png", str(tmp_path / "one.png")]) == 0
    assert (tmp_path / "one.png").exists()
    assert main(["grasp-sheet", str(out), "--index", "99"]) == 2


def test_cli_sample_accepts_a_mesh_path_and_reports_failure(tmp_path, capsys):
    import trimesh

    big = tmp_path / "crate.obj"
    trimesh.creation.box(extents=[600, 600, 600]).export(big)
    rc = main(["sample", f"object={big}", "object.unit=mm", "hand=panda", "n=2", f"out={tmp_path / 'o'}",
               "sampler.max_candidates=128", "sampler.batch=128"])
    assert rc == 2
    assert "0 accepted" in capsys.readouterr().err


def test_cli_multirun_writes_one_folder_per_pair(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["sample", "-m", "object=gelatin_box", "hand=fetch,panda", "n=2", "sampler.max_candidates=128",
               "sampler.batch=128", "physics.enabled=false", "sheet=false"])
    assert rc == 0
    for hand in ("fetch", "panda"):
        summary = json.loads((tmp_path / "outputs/grasps/gelatin_box" / hand / "summary.json").read_text())
        assert summary["hand"] == hand and summary["selected"] == 2


def test_cli_sample_unknown_hand_lists_the_hands(capsys):
    assert main(["sample", "object=cracker_box", "hand=shadow"]) == 2
    assert "valid hands: allegro, barrett, fetch, human, panda" in capsys.readouterr().err


def test_seat_candidates_are_the_untested_best_share_by_epsilon():
    from ngdata.sample_app import seat_candidates

    eps = np.array([0.1, 0.5, 0.9, 0.3, 0.2, 0.05, 0.4, 0.6])
    tested = np.zeros(8, bool)
    np.testing.assert_array_equal(seat_candidates(eps, tested, 0.25), [2, 7])  # the top quarter, best first
    tested[2] = True
    np.testing.assert_array_equal(seat_candidates(eps, tested, 0.5), [7, 1, 6])
    np.testing.assert_array_equal(seat_candidates(eps, tested, 1.0)[:2], [7, 1])  # share 1: every untested one
    assert len(seat_candidates(np.zeros(0), np.zeros(0, bool), 0.25)) == 0
    # where the top share begins: a re-posed grasp below it is not kept (it would not have been tested)
    from ngdata.sample_app import seat_threshold

    assert seat_threshold(np.arange(9.0), 0.25) == 6.0 and seat_threshold(np.arange(9.0), 1.0) == -np.inf


def test_reposing_starts_only_where_grasps_rarely_seat_as_sampled(tmp_path):
    from ngdata.sample_app import reposing

    assert not reposing(49, 0, 50, 0.12)  # not before repose_after seat tests
    assert reposing(50, 5, 50, 0.12) and not reposing(50, 6, 50, 0.12)  # 10 % seated: on; 12 %: off
    assert reposing(200, 20, 50, 0.12) and not reposing(200, 40, 50, 0.12)  # decided again at every test
    assert reposing(0, 0, 0, 1.0) and reposing(5, 5, 0, 1.0)  # rate 1 from 0: always
    assert not reposing(100, 0, 0, 0.0)  # rate 0: never
    with pytest.raises(NgDataError, match="repose_below_rate=1.5"):
        run_sample("cracker_box", "human", 2, 3, tmp_path, SamplerSettings(repose_below_rate=1.5), PhysicsSettings(),
                   sheet=False)


def test_the_seat_test_selects_seated_grasps_first(tmp_path):
    """With a seat limit the best quarter by epsilon are seated in PyBullet until n pass; they are
    selected first, and the summary says how many were tested."""
    settings = SamplerSettings(max_candidates=1024, batch=128, accept_factor=3, seat_max_m={"human": 0.01},
                               repose_max_m={"human": 0.03}, repose_below_rate=1.0, repose_after=0)  # always
    s = run_sample("cracker_box", "human", 2, 3, tmp_path / "seat", settings, PhysicsSettings(duration_s=0.2),
                   sheet=False)
    assert s["seat_max_m"] == 0.01 and s["seat_tested"] >= s["seated"] > 0
    assert s["seated_selected"] == pytest.approx(min(1.0, s["seated"] / 2))
    assert s["seated"] <= 2 or s["candidates"] == 1024  # sampling stops once n are seated
    # the seated grasps went on to the gravity tests as they seated: the verdicts of a check of their own
    assert s["checked_as_seated"] == min(s["seated"], 2)
    assert f"({s['checked_as_seated']} checked as they seated)" in format_summary(s)
    stored = read_grasps(tmp_path / "seat" / "grasps.zarr")
    with grasp_simulator(load_object("cracker_box"), load_hand("human"), PhysicsSettings(duration_s=0.2)) as sim:
        for T, q, ok, disp in zip(stored["T_base"], stored["q"], stored["sim_success"], stored["sim_displacement_m"],
                                  strict=True):
            held, d = sim.check(T, q)
            assert held == ok and np.allclose(d.astype(np.float32), disp, rtol=0, atol=0, equal_nan=True)
    # a grasp whose object moved 1-3 cm but stayed in the hand was re-posed where it came to: stored as
    # that grasp, which passes the sampler's own checks and seats from where it is stored
    assert s["repose_max_m"] == 0.03 and s["reposed_tested"] >= s["reposed"] >= s["reposed_selected"] >= 1
    assert f"{s['reposed']} of {s['reposed_tested']} seated" in format_summary(s)
    obj, human = load_object("cracker_box"), load_hand("human")
    checks = evaluate(obj, exact_check_hand("human", settings), stored["T_base"], stored["q"], settings)
    assert [reason for reason, _ in checks] == [None, None]
    with grasp_simulator(obj, human, PhysicsSettings(duration_s=0.2)) as sim:
        assert all(sim.seat(T, q) < 0.01 for T, q in zip(stored["T_base"], stored["q"], strict=True))
    # without re-posing, the same seed seats only grasps as sampled
    plain = SamplerSettings(max_candidates=1024, batch=128, accept_factor=3, seat_max_m={"human": 0.01},
                            repose_max_m={})
    p = run_sample("cracker_box", "human", 2, 3, tmp_path / "plain", plain, PhysicsSettings(duration_s=0.2),
                   sheet=False)
    assert p["repose_max_m"] is None and p["reposed_tested"] == 0 and p["seat_tested"] > s["seat_tested"]
    with pytest.raises(NgDataError, match=r"repose_max_m.human=0.005: must be above the hand's seat limit"):
        run_sample("cracker_box", "human", 2, 3, tmp_path / "bad", SamplerSettings(repose_max_m={"human": 0.005}),
                   PhysicsSettings(), sheet=False)
    with pytest.raises(NgDataError, match=r"seat_order.human='best': expected 'epsilon' or 'diverse'"):
        run_sample("cracker_box", "human", 2, 3, tmp_path / "bad", SamplerSettings(seat_order={"human": "best"}),
                   PhysicsSettings(), sheet=False)
    with pytest.raises(NgDataError, match=r"repose_rounds=0: must be a whole number >= 1"):
        run_sample("cracker_box", "human", 2, 3, tmp_path / "bad", SamplerSettings(repose_rounds=0),
                   PhysicsSettings(), sheet=False)
    # the human hand's approaches adapt by default: the classes' counts add up, and the summary says so
    tried, acc = np.array(s["approach_classes"]["tried"]), np.array(s["approach_classes"]["accepted"])
    assert s["adapt_floor"] == 0.1 and tried.sum() == s["candidates"] and acc.sum() == s["accepted"]
    assert "adaptive approaches (floor 0.1)" in format_summary(s)
    # physics off: no seat test (it needs the simulator); the plain tiers as before
    off = run_sample("cracker_box", "human", 2, 3, tmp_path / "off", settings, PhysicsSettings(enabled=False),
                     sheet=False)
    assert off["seat_max_m"] is None and off["seat_tested"] == 0
    with pytest.raises(NgDataError, match="seat_max_m.human"):
        run_sample("cracker_box", "human", 2, 3, tmp_path / "bad", SamplerSettings(seat_max_m={"human": -1.0}),
                   PhysicsSettings(enabled=False), sheet=False)


def test_the_allegro_seat_tests_its_grasps_by_default_in_farthest_point_order(tmp_path):
    settings = SamplerSettings(max_candidates=512, batch=128, accept_factor=3)  # the defaults: seat test, diverse
    assert settings.seat_max_m["allegro"] == 0.01 and settings.seat_order["allegro"] == "diverse"
    s = run_sample("cracker_box", "allegro", 3, 0, tmp_path / "a", settings, PhysicsSettings(duration_s=0.2),
                   sheet=False)
    assert s["seat_max_m"] == 0.01 and s["seat_tested"] >= s["seated"] > 0
    stored = read_grasps(tmp_path / "a" / "grasps.zarr")
    seated = stored["sim_settle_m"] < 0.01
    assert seated[: min(s["seated"], 3)].all()  # the seated grasps are selected first
    # the seated grasps' verdicts are those of a check of their own
    with grasp_simulator(load_object("cracker_box"), load_hand("allegro"), PhysicsSettings(duration_s=0.2)) as sim:
        for T, q, ok in zip(stored["T_base"][seated], stored["q"][seated], stored["sim_success"][seated], strict=True):
            assert sim.check(T, q)[0] == ok


def test_a_diverse_seat_order_goes_farthest_first_from_the_seated_grasps():
    from ngdata.sample_app import diverse_seat_order

    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, 0, 3] = [0.0, 0.01, 0.02, 0.10, 0.05]  # palms along x (metres)
    q = np.zeros((5, 1))
    seated = np.array([True, False, False, False, False])
    # grasp 4 was tested and did not seat: not a candidate
    order = diverse_seat_order(T, q, np.array([1, 2, 3]), seated, "position", np.zeros(1), np.ones(1))
    assert order.tolist() == [3, 2, 1]  # 10 cm from the seated one, then 2 cm, then 1 cm from the nearest
