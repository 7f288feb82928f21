"""Manipulation to a target configuration as one Drake diagram, closed on the camera.

The station (arm, table, object, RGB-D camera), the :class:`FeatureTracker`, the
:class:`PushController`, the :class:`ConfigurationEstimator` (re-perception of the
discovered model's configuration from the tracks of each push) and the
:class:`TargetConfigurationPlanner` (the cvxpy MPC) in one diagram:

- the camera's color, depth and label images -> ``feature_tracker`` -> ``tracks`` ->
  ``configuration_estimator``, whose ``interaction`` output restarts the tracker when an
  interaction starts and when its push phase begins;
- ``push_controller``'s ``phase`` -> the estimator (when the push is done it registers the
  model to the tracks and updates ``q_estimate``); its ``done`` -> the planner;
- the estimator's ``q_estimate`` (and ``observation``: was the pushed joint
  re-perceived) -> ``target_configuration_planner`` -> ``command`` -> the controller
  (and the estimator, which reads the pushed link from it); the estimator's
  ``object_points`` (the model's link boxes at the estimate) and the camera's depth and
  label images -> ``clearance_cloud`` (:class:`systems.clearance_cloud.ClearanceCloud`:
  the depth points above the table, the arm's pixels filled with the depth last seen
  there) -> the controller's ``object_points`` (its approach clears them); the
  controller's ``torque`` -> the arm;
- the clearance cloud's ``depth_points`` -> the planner's ``scene_points``: each planned
  contact point moves back to the first surface the camera shows along the push
  (:func:`planning.target_mpc.first_touch`; a drawer's handle stands out of its box).

A simulator advances it; nothing runs between pushes from Python. This is the same loop
as :func:`diagrams.manipulate.run_closed_loop` (which ``ipm manipulate`` runs, one
``run_interaction`` per push, to save overlays per push) with one difference: the
approach clears the depth points seen now (and where the arm hides them, those seen
last) but not, as the Python loop's also does, the points where the last push's features
were last seen (``known_points`` may give it such points at the start: the office
door's seed 0 in ``benchmarks/tasks.py``, where the arm parked after the discovery push
hides the leaf's top edge).

Usage::

    md = build_manipulation_diagram(scenario, model, "joint_0_1=30deg", q0)
    status = md.run(max_time_s=120.0)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder

from diagrams.interactive_perception import ExploreConfig, add_world_systems
from diagrams.scenario import Scenario
from diagrams.station import MakeStation, Station
from planning.reperception import ReperceptionConfig
from planning.target_mpc import TargetModel
from systems.clearance_cloud import ClearanceCloud
from systems.configuration_estimator import ConfigurationEstimator
from systems.feature_tracker import FeatureTracker
from systems.push_controller import PushController
from systems.target_configuration_planner import (
    PlannerStatus,
    TargetConfigurationPlanner,
    TargetPlannerConfig,
)

__all__ = ["ManipulationDiagram", "build_manipulation_diagram"]


@dataclass
class ManipulationDiagram:
    """The built diagram and its parts.

    Attributes:
        diagram: the Diagram (named "manipulation").
        station: the station it contains.
        tracker, controller, estimator, planner: its systems.
        clearance: the ``ClearanceCloud`` (None when ``config.clearance_voxel_m`` is 0:
            the controller then clears only the model's link boxes).
        simulator: a Simulator of ``diagram``, initialized.
    """

    diagram: Diagram
    station: Station
    tracker: FeatureTracker
    controller: PushController
    estimator: ConfigurationEstimator
    planner: TargetConfigurationPlanner
    simulator: Simulator
    clearance: ClearanceCloud | None = None

    @property
    def context(self):
        """The simulator's root context."""
        return self.simulator.get_mutable_context()

    def status(self) -> PlannerStatus:
        """The planner's status now."""
        return self.planner.GetOutputPort("status").Eval(
            self.planner.GetMyContextFromRoot(self.context)
        )

    def q_estimate(self) -> dict:
        """The estimator's configuration estimate now."""
        return self.estimator.GetOutputPort("q_estimate").Eval(
            self.estimator.GetMyContextFromRoot(self.context)
        )

    def run(
        self,
        max_time_s: float,
        *,
        step_s: float = 0.5,
        on_step: Callable[[ManipulationDiagram], None] | None = None,
    ) -> PlannerStatus:
        """Advances the simulation until the planner finishes or ``max_time_s`` (simulated).

        Args:
            max_time_s: the simulated time limit, s (from the context's time now).
            step_s: the simulation chunk between checks of the planner's status, s.
            on_step: called after each chunk (progress, logging).

        Returns:
            The planner's last status: "reached", "infeasible", "budget spent", or still
            "waiting"/"moving" when the time limit came first.

        Raises:
            ValueError: a non-positive time limit or step.
        """
        if not max_time_s > 0 or not step_s > 0:
            raise ValueError(
                f"max_time_s, step_s: expected positive times in s, got {max_time_s}, {step_s}"
            )
        end = self.context.get_time() + float(max_time_s)
        status = self.status()
        while self.context.get_time() < end - 1e-9 and status.status in ("waiting", "moving"):
            self.simulator.AdvanceTo(min(end, self.context.get_time() + step_s))
            status = self.status()
            if on_step is not None:
                on_step(self)
        return status


def build_manipulation_diagram(
    scenario: Scenario,
    model: TargetModel,
    target,
    q0: Mapping | None = None,
    *,
    config: ExploreConfig | None = None,
    planner_config: TargetPlannerConfig | None = None,
    reperception: ReperceptionConfig | None = None,
    plant_state=None,
    known_points=None,
    meshcat=None,
) -> ManipulationDiagram:
    """Builds the one-diagram closed loop (see the module docstring) and its simulator.

    Args:
        scenario: the station scenario (the object to move, the camera).
        model: the discovered model (e.g. from
            :func:`planning.target_mpc.target_model_from_kinematic_model` or
            :func:`diagrams.manipulate.load_target_model`).
        target: a target string (``"joint_0_1=90deg"``) or mapping joint name -> value.
        q0: the configuration estimate at the start (model coordinates; default: joints
            at 0, floating bodies at the model's pose).
        config: the tracker's and the controller's parameters (``tracker``,
            ``controller``, ``park``). Default: ``ExploreConfig(park=True)``, as
            ``ipm manipulate``: the arm parks out of the camera's view after each push and
            the estimator also reads each interaction from its first frame to the parked
            view. Held after the retract, the arm hides part of the pushed link at the
            push's end (scissors from the catalog model to -12 deg: the estimate 2.05 deg
            short of the truth held, 1.03 deg parked).
        planner_config: the planner's timing, budget and MPC parameters. Its
            ``touch_radius_m`` and ``touch_look_ahead_m`` are replaced, as the Python loop
            sets them: the fingertip's radius plus ``reperception.touch_margin_m``, and
            ``reperception.touch_look_ahead_m`` (0 without the clearance cloud).
        reperception: the re-perception parameters.
        plant_state: the plant's positions and velocities to start from (the plant's
            order, e.g. ``plant.GetPositionsAndVelocities(context)`` of a station built
            from the same scenario, where the object was explored); None: the scenario's.
        known_points: (K, 3) world points of the objects seen before (e.g. the explored
            scene's, :meth:`InteractivePerception.clearance_points`): the approach clears
            them too. The arm, parked where the last push left it, hides part of the scene
            from the camera when the diagram starts.
        meshcat: a Meshcat to visualize into, or None.

    Returns:
        The :class:`ManipulationDiagram`, its simulator initialized (the first push is
        planned at time 0).

    Raises:
        ValueError: a bad scenario, model, target (unknown joint, outside the observed
            range, bad units) or configuration.
    """
    config = ExploreConfig(park=True) if config is None else config
    if not isinstance(config, ExploreConfig):
        raise ValueError(f"config: expected an ExploreConfig, got {type(config).__name__}")
    rep = reperception or ReperceptionConfig()
    # The first-touch correction as in the Python loop: the fingertip's radius plus the
    # re-perception's margin, up to its look-ahead (0 there: off here too).
    planner_config = dataclasses.replace(
        planner_config or TargetPlannerConfig(),
        touch_radius_m=config.controller.fingertip_radius + rep.touch_margin_m,
        touch_look_ahead_m=rep.touch_look_ahead_m if config.clearance_voxel_m > 0 else 0.0,
    )
    planner = TargetConfigurationPlanner(model, target, config=planner_config)
    planner.set_name("target_configuration_planner")
    estimator = ConfigurationEstimator(model, q0, config=reperception)
    estimator.set_name("configuration_estimator")
    station = MakeStation(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    tracker, controller = add_world_systems(builder, station, config)
    builder.AddSystem(planner)
    builder.AddSystem(estimator)
    connect = builder.Connect
    connect(tracker.GetOutputPort("tracks"), estimator.GetInputPort("tracks"))
    if config.park:  # only a parked arm leaves the interaction's last view unhidden
        connect(tracker.GetOutputPort("view"), estimator.GetInputPort("view"))
    connect(controller.GetOutputPort("phase"), estimator.GetInputPort("phase"))
    connect(planner.GetOutputPort("command"), estimator.GetInputPort("command"))
    connect(estimator.GetOutputPort("interaction"), tracker.GetInputPort("interaction"))
    clearance = None
    if config.clearance_voxel_m > 0:
        cam = station.camera
        clearance = builder.AddSystem(
            ClearanceCloud(
                cam.K,
                np.asarray(cam.X_WC),
                arm_labels=[int(b) for b in station.plant.GetBodyIndices(station.arm)],
                workspace_min_W=config.workspace_min_W,
                workspace_max_W=config.workspace_max_W,
                min_height_m=config.min_height_m,
                voxel_m=config.clearance_voxel_m,
                known_points=known_points,
            )
        )
        clearance.set_name("clearance_cloud")
        sd = station.diagram
        for image in ("depth", "label"):
            connect(
                sd.GetOutputPort(f"{cam.name}.{image}_image"),
                clearance.GetInputPort(f"{image}_image"),
            )
        connect(estimator.GetOutputPort("object_points"), clearance.GetInputPort("extra_points"))
        connect(clearance.GetOutputPort("points"), controller.GetInputPort("object_points"))
        connect(clearance.GetOutputPort("depth_points"), planner.GetInputPort("scene_points"))
    else:
        connect(estimator.GetOutputPort("object_points"), controller.GetInputPort("object_points"))
    connect(estimator.GetOutputPort("q_estimate"), planner.GetInputPort("q_estimate"))
    connect(estimator.GetOutputPort("observation"), planner.GetInputPort("observation"))
    connect(controller.GetOutputPort("done"), planner.GetInputPort("done"))
    connect(planner.GetOutputPort("command"), controller.GetInputPort("command"))
    diagram = builder.Build()
    diagram.set_name("manipulation")
    simulator = Simulator(diagram)
    if plant_state is not None:
        plant = station.plant
        x = np.asarray(plant_state, dtype=float).reshape(-1)
        n = plant.num_positions() + plant.num_velocities()
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            raise ValueError(
                f"plant_state: expected {n} finite positions and velocities, got shape {x.shape}"
            )
        plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
        plant.SetPositionsAndVelocities(plant_context, x)
    simulator.Initialize()
    return ManipulationDiagram(
        diagram=diagram,
        station=station,
        tracker=tracker,
        controller=controller,
        estimator=estimator,
        planner=planner,
        simulator=simulator,
        clearance=clearance,
    )
