"""The object catalog: parametric articulated objects with ground truth.

``get_object(name_or_path, **params)`` returns a :class:`CatalogObject` (a
catalog name from :func:`object_names` or a user ``.sdf``/``.urdf`` path);
``CatalogObject.add_to_plant`` parses it into a MultibodyPlant and
``CatalogObject.ground_truth`` reads back its true bodies and joints
(:class:`ObjectGroundTruth`) for tests, benchmarks and evaluation only.
"""

from diagrams.objects import planar as _planar  # noqa: F401  (registers objects)
from diagrams.objects import scenes as _scenes  # noqa: F401  (registers objects)
from diagrams.objects.catalog import CatalogObject, get_object, object_names, register
from diagrams.objects.ground_truth import (
    BodyGroundTruth,
    JointGroundTruth,
    ObjectGroundTruth,
    compute_ground_truth,
)
from diagrams.objects.textures import TEXTURE_NAMES, texture_path, texture_uri

__all__ = [
    "TEXTURE_NAMES",
    "BodyGroundTruth",
    "CatalogObject",
    "JointGroundTruth",
    "ObjectGroundTruth",
    "compute_ground_truth",
    "get_object",
    "object_names",
    "register",
    "texture_path",
    "texture_uri",
]
