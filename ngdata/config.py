"""Typed schemas of the Hydra config groups (a misspelt key or a wrong type fails at once).

Each YAML file in ``conf/object/`` and ``conf/hand/`` lists its schema first in its defaults list,
and carries a ``_target_`` that builds the object with :func:`hydra.utils.instantiate`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hydra.core.config_store import ConfigStore

from ngdata.physics import PhysicsSettings
from ngdata.sampler import SamplerSettings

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
    grasp_object: str = "cracker_box"  # grasps sampled for every hand on this object
    grasp_n: int = 8  # grasps per hand (0: skip sampling)
    grasp_max_candidates: int = 1024


@dataclass
class SampleConf:
    """``ngdata sample``: grasps of one (object, hand) pair."""

    object: ObjectConf = field(default_factory=ObjectConf)  # group object/ (or a mesh path)
    hand: HandConf = field(default_factory=HandConf)  # group hand/
    n: int = 60  # grasps to select
    seed: int = 0
    out: str = "outputs/grasps/${object_label:${object.name_or_path}}/${hand.name}"
    select_metric: str = "pose"  # pose | position (the paper's)
    sheet: bool = True  # write sheet.png
    overwrite: bool = False  # replace the grasps an earlier sample wrote to out= (else refused)
    sampler: SamplerSettings = field(default_factory=SamplerSettings)
    physics: PhysicsSettings = field(default_factory=PhysicsSettings)


def object_label(name_or_path: str) -> str:
    """A folder-safe label for an object: the paper's short name for its YCB id, or the stem."""
    from ngdata.objects import PAPER_OBJECTS

    stem = Path(str(name_or_path)).stem
    return {v: k for k, v in PAPER_OBJECTS.items()}.get(stem, stem)


def group_options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml") if p.stem not in ("schema", "mesh"))


def rewrite_object_override(argv: list[str]) -> list[str]:
    """``object=VALUE`` selects conf/object/VALUE.yaml (``a,b`` sweeps over them); any other value
    (YCB ids or mesh paths, comma-separated for a sweep) becomes
    ``object=mesh object.name_or_path=VALUE``. ``hand=`` values must name conf/hand/ files."""
    from ngdata.errors import UnknownNameError

    out = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key == "hand":
            for name in value.split(","):  # a sweep lists several
                if name not in group_options("hand"):
                    raise UnknownNameError("hand", name, group_options("hand"))
        options = group_options("object") + ["mesh"]
        if sep and key == "object" and not all(v in options for v in value.split(",")):
            out += ["object=mesh", f"object.name_or_path={value}"]
        else:
            out.append(arg)
    return out


def register_configs() -> None:
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("object_label"):
        OmegaConf.register_new_resolver("object_label", object_label)
    cs = ConfigStore.instance()
    cs.store(group="object", name="schema", node=ObjectConf)
    cs.store(group="hand", name="schema", node=HandConf)
    cs.store(name="demo_schema", node=DemoConf)
    cs.store(name="sample_schema", node=SampleConf)
    from ngdata.build import BuildPlan

    cs.store(name="build_schema", node=BuildPlan)
