"""Facts about hands as plain dicts (what ``ngdata hands`` and ``ngdata hand`` print)."""

from __future__ import annotations

from ngdata.hands import load_hand


def hand_entry(name: str) -> dict:
    """The catalogue entry of one hand: name, dof, joints, links, source, licence, frames."""
    h = load_hand(name)
    return {
        "name": h.name,
        "title": h.spec.title,
        "dof": h.dof,
        "joints": h.joint_names,
        "links": h.mesh_links,
        "fingers": [f.name for f in h.spec.fingers],
        "source": h.spec.source,
        "license": h.spec.license,
        "articulation": h.spec.articulation,
    }


def hand_facts(name: str, q_preset: str = "open") -> dict:
    h = load_hand(name)
    q = h.preset(q_preset)
    facts = h.facts(q)
    facts["q_preset"] = q_preset
    return facts
