"""The object catalog: parametric articulated objects with ground truth.

``get_object(name_or_path, **params)`` returns a :class:`CatalogObject` (a
catalog name from :func:`object_names` or a user ``.sdf``/``.urdf`` path);
``CatalogObject.add_to_plant`` parses it into a MultibodyPlant and
``CatalogObject.ground_truth`` reads back its true bodies and joints
(:class:`ObjectGroundTruth`) for tests, benchmarks and evaluation only.

Objects (sizes and joints in each factory's docstring):

* planar tools lying flat (``planar.py``): scissors, shears, pliers (a vertical
  revolute joint each), stapler (on its side: a vertical hinge at one end),
  stapler_upright (a horizontal hinge with a torsion spring),
  wooden_toy (R-P-R), planar_chain (any "R"/"P" string, e.g. ``spec="RRPR"``;
  its ``name`` is ``chain_<spec>``) and the thesis's chains chain_PRPRPRP,
  chain_RPRPRPR, chain_RRRRRRRR, chain_RRPRPRRPR;
* the ten 3-D scenes of thesis chapter 10 (``scenes.py``): box_with_flap,
  office_door, refrigerator, laptop, cupboard, shelf_on_wheels, toy_train,
  tricycle, elevator, drawers, with the thesis's static distractors.

Every link carries a procedural, corner-rich texture (``textures.py``, PNGs in
``diagrams/models/textures``). ``preview.render_object`` renders one object at
the default camera for tests and benchmarks.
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
