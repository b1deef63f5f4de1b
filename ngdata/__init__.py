"""ngdata: a multi-hand grasp dataset builder (the data half of NeuralGrasps).

The geometry layer lives here:

- :mod:`ngdata.objects` loads YCB objects or user meshes as watertight manifolds in metres.
- :mod:`ngdata.sdf` answers batched exact signed-distance queries.
- :mod:`ngdata.hands` builds the five hands as kinematic models that pose by the thousand.

The dataset: :mod:`ngdata.build` (``ngdata build``) writes one versioned Zarr store that
:func:`open_dataset` reads (:mod:`ngdata.store`; format in docs/dataset_format.md).
"""

from ngdata.errors import NgDataError

__all__ = ["NgDataError", "ObjectMesh", "list_objects", "load_object", "load_hand", "list_hands", "open_dataset"]
__version__ = "0.1.0"


def __getattr__(name: str):
    # The geometry modules import trimesh, manifold3d and PyBullet data; load them on first use only,
    # so that `ngdata.errors` (which ngmodel's training core imports) needs none of them.
    if name in ("ObjectMesh", "list_objects", "load_object"):
        from ngdata import objects

        return getattr(objects, name)
    if name in ("load_hand", "list_hands"):
        from ngdata import hands

        return getattr(hands, name)
    if name == "open_dataset":
        from ngdata.store import open_dataset

        return open_dataset
    raise AttributeError(name)
