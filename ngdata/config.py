"""Typed schemas of the Hydra config groups (a misspelt key or a wrong type fails at once).

Each YAML file in ``conf/object/`` and ``conf/hand/`` lists its schema first in its defaults list,
and carries a ``_target_`` that builds the object with :func:`hydra.utils.instantiate`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hydra.core.config_store import ConfigStore

#: The repository's ``conf/`` folder (the project is installed in editable mode).
CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


@dataclass
class ObjectConf:
    """An object: a YCB id or name, or a mesh file with its unit."""

    _target_: str = "ngdata.objects.load_object"
    name_or_path: str = "003_cracker_box"
    unit: str | None = None  # m | cm | mm; None = metres


@dataclass
class HandConf:
    """A hand by name, with its surface sampling."""

    _target_: str = "ngdata.hands.load_hand"
    name: str = "fetch"
    surface_points: int = 2048  # surface samples over the whole hand
    seed: int = 0  # seed of the surface samples


@dataclass
class DemoConf:
    """``ngdata demo``: facts and pictures of the objects and hands."""

    out: str = "outputs/demo"
    objects: list[str] = field(default_factory=lambda: [
        "cracker_box", "soup_can", "mustard_bottle", "pudding_box", "gelatin_box", "potted_meat_can",
        "bleach_cleanser"])
    hands: list[str] = field(default_factory=lambda: ["fetch", "panda", "barrett", "allegro", "human"])
    image_size: int = 256


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(group="object", name="schema", node=ObjectConf)
    cs.store(group="hand", name="schema", node=HandConf)
    cs.store(name="demo_schema", node=DemoConf)
