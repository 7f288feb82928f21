"""A LeafSystem shell around :func:`perception.object_model.object_model_sdf`."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.parsing import Parser
from pydrake.systems.framework import LeafSystem

from perception.evidence import KinematicModel
from perception.object_model import ObjectModelConfig, object_model_sdf

__all__ = ["ObjectModelBuilder", "add_object_model_to_plant"]


def add_object_model_to_plant(
    plant,
    model: KinematicModel,
    *,
    name: str = "discovered_object",
    config: ObjectModelConfig | None = None,
    X_WM=None,
) -> list:
    """Parses a discovered model into ``plant`` (before ``Finalize``).

    Args:
        plant: a ``MultibodyPlant`` that is not finalized.
        model: an ok ``KinematicModel``.
        name: the model instance name (renamed automatically if taken).
        config: geometry and limits (:class:`perception.object_model.ObjectModelConfig`).
        X_WM: optional (4, 4) pose of the model frame in the world.

    Returns:
        The added ``ModelInstanceIndex`` list.

    Raises:
        ValueError: if the model is not ok (see ``object_model_sdf``) or the plant is
            already finalized.
    """
    if plant.is_finalized():
        raise ValueError("plant: expected a plant that is not finalized yet")
    sdf = object_model_sdf(model, name=name, config=config, X_WM=X_WM)
    parser = Parser(plant)
    parser.SetAutoRenaming(True)
    return list(parser.AddModelsFromString(sdf, "sdf"))


class ObjectModelBuilder(LeafSystem):
    """Writes the SDFormat model of the perceived object.

    .. pydrake_system::

        name: ObjectModelBuilder
        input_ports:
        - kinematic_model
        output_ports:
        - sdf
        - message

    Ports:
        kinematic_model: abstract ``KinematicModel``.
        sdf: abstract ``str``, the SDFormat 1.9 text of the model; empty while the model
            is not ok (too little evidence is a state, not an error).
        message: abstract ``str``: empty when ``sdf`` holds a model, else why not.

    Both outputs are computed on demand and cached until the input changes. Meshes are not
    used (the text must load on its own): visuals and collisions are the bodies' boxes.

    Args:
        name: the SDF model name.
        config: geometry, inertia and joint-limit parameters.
        X_WM: optional (4, 4) pose of the model frame in the world.

    Raises:
        ValueError: for a config of the wrong type or a malformed ``X_WM``.
    """

    def __init__(
        self,
        *,
        name: str = "discovered_object",
        config: ObjectModelConfig = ObjectModelConfig(),  # noqa: B008 (frozen dataclass)
        X_WM=None,
    ):
        super().__init__()
        if not isinstance(config, ObjectModelConfig):
            raise ValueError(f"config: expected an ObjectModelConfig, got {type(config).__name__}")
        if X_WM is not None:
            X_WM = np.array(X_WM, dtype=float)
            if X_WM.shape != (4, 4) or not np.all(np.isfinite(X_WM)):
                raise ValueError(f"X_WM: expected a finite (4, 4) transform, got {X_WM.shape}")
        self._name = name
        self._config = config
        self._X_WM = X_WM
        self._input = self.DeclareAbstractInputPort(
            "kinematic_model",
            AbstractValue.Make(
                KinematicModel(bodies=(), joints=(), ok=False, message="no model yet")
            ),
        )
        ticket = {self.input_port_ticket(self._input.get_index())}
        self.DeclareAbstractOutputPort(
            "sdf", lambda: AbstractValue.Make(""), self._calc_sdf, prerequisites_of_calc=ticket
        )
        self.DeclareAbstractOutputPort(
            "message",
            lambda: AbstractValue.Make(""),
            self._calc_message,
            prerequisites_of_calc=ticket,
        )

    def _build(self, context) -> tuple[str, str]:
        if not self._input.HasValue(context):
            return "", "kinematic_model is not connected"
        model = self._input.Eval(context)
        if not isinstance(model, KinematicModel):
            return "", f"kinematic_model: expected a KinematicModel, got {type(model).__name__}"
        if not model.ok:
            return "", model.message or "the kinematic model is not ok"
        if not model.bodies:
            return "", "the kinematic model has no bodies"
        try:
            return (
                object_model_sdf(model, name=self._name, config=self._config, X_WM=self._X_WM),
                "",
            )
        except ValueError as e:
            return "", str(e)

    def _calc_sdf(self, context, output) -> None:
        output.set_value(self._build(context)[0])

    def _calc_message(self, context, output) -> None:
        output.set_value(self._build(context)[1])

    def add_to_plant(self, plant, model: KinematicModel, *, name: str | None = None) -> list:
        """Parses ``model`` into ``plant`` with this builder's config and pose.

        Args:
            plant: a ``MultibodyPlant`` that is not finalized.
            model: an ok ``KinematicModel``.
            name: the instance name (default: this builder's name).

        Returns:
            The added ``ModelInstanceIndex`` list.

        Raises:
            ValueError: as :func:`add_object_model_to_plant`.
        """
        return add_object_model_to_plant(
            plant, model, name=name or self._name, config=self._config, X_WM=self._X_WM
        )
