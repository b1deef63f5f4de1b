import logging

import pytest

logging.getLogger("trimesh").setLevel(logging.ERROR)


@pytest.fixture(scope="session")
def all_hands():
    from ngdata.hands import HAND_NAMES, load_hand

    return {n: load_hand(n) for n in HAND_NAMES}
