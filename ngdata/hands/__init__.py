"""The five hands as kinematic models: Fetch, Franka Panda, Barrett BH8, Allegro, human (anny)."""

from ngdata.hands.hand import Finger, Hand, HandSpec, PosedHand
from ngdata.hands.specs import HAND_NAMES, list_hands, load_hand

__all__ = ["Finger", "Hand", "HandSpec", "PosedHand", "HAND_NAMES", "list_hands", "load_hand"]
