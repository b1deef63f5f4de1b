"""The paper's reported numbers (NeuralGrasps, CoRL 2022, Table 1: test set; Table 2), for side-by-side reports."""

HANDS = ("fetch", "barrett", "human", "allegro", "panda")

#: object -> CD object, CD per hand (x1e-3, normalised units), Near Z, Near GT, Far Z, Far GT
TABLE1 = {
    "cracker_box": (1.33, {"fetch": 1.44, "barrett": 5.52, "human": 2.86, "allegro": 3.03, "panda": 2.48}, 0.81, 0.88, 0.19, 0.15),
    "soup_can": (2.60, {"fetch": 4.95, "barrett": 4.06, "human": 3.21, "allegro": 3.97, "panda": 4.20}, 0.73, 0.84, 0.13, 0.09),
    "mustard_bottle": (1.05, {"fetch": 2.38, "barrett": 3.39, "human": 2.05, "allegro": 2.09, "panda": 4.14}, 0.80, 0.87, 0.14, 0.10),
    "pudding_box": (1.49, {"fetch": 5.27, "barrett": 8.27, "human": 5.45, "allegro": 3.80, "panda": 5.40}, 0.77, 0.84, 0.25, 0.16),
    "gelatin_box": (1.20, {"fetch": 5.42, "barrett": 7.04, "human": 4.72, "allegro": 3.74, "panda": 3.72}, 0.75, 0.81, 0.22, 0.14),
    "potted_meat_can": (2.13, {"fetch": 3.63, "barrett": 3.78, "human": 3.06, "allegro": 4.45, "panda": 1.78}, 0.76, 0.83, 0.21, 0.12),
    "bleach_cleanser": (7.82, {"fetch": 2.45, "barrett": 5.63, "human": 7.22, "allegro": 5.41, "panda": 14.08}, 0.86, 0.91, 0.16, 0.13),
}


def paper_row(object_name: str) -> dict | None:
    if object_name not in TABLE1:
        return None
    cd, hands, nz, ngt, fz, fgt = TABLE1[object_name]
    return {"cd_object": cd, **{f"cd_{h}": v for h, v in hands.items()}, "near_z": nz, "near_gt": ngt,
            "far_z": fz, "far_gt": fgt}
