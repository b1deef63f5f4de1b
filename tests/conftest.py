import logging

import pytest

logging.getLogger("trimesh").setLevel(logging.ERROR)


@pytest.fixture(scope="session")
def all_hands():
    from ngdata.hands import HAND_NAMES, load_hand

    return {n: load_hand(n) for n in HAND_NAMES}


def tiny_plan(out, hands=("fetch", "panda", "barrett"), **kw):
    """A build plan small enough for tests: the cracker box, a few grasps per hand, few views."""
    from ngdata.build import BuildPlan

    plan = BuildPlan(out=str(out), objects=["cracker_box"], hands=list(hands), grasps_per_hand=4,
                     train_per_hand=3, test_per_hand=1, **kw)
    plan.sampler.max_candidates = 1024
    plan.render.views, plan.render.size, plan.render.cloud_points = 12, 96, 4000
    plan.sdf.num_samples = 4000
    plan.build.workers = 1
    return plan


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory):
    """A complete tiny dataset store (built once per test session); returns its path."""
    from ngdata.build import run_build

    plan = tiny_plan(tmp_path_factory.mktemp("tiny_build"))
    summary = run_build(plan, show_progress=False)
    return summary["store"]
