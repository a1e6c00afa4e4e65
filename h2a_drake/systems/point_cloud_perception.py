"""The ``PointCloudPerception`` system: camera depth images -> a fused scene cloud and task-object clouds.

Thin: it back-projects each camera's depth image and calls :func:`h2a_drake.planning.perception.perceive`
(crop, voxel grid, self-filter at the measured arm configuration, table-plane removal, clustering, matching
to the task objects by size (and colour), planar pose fit). The default segmentation is geometric and needs
no simulator; the sim's label images are read only when ``params.privileged_labels`` is set. Perception is
slow, so it runs in a forced unrestricted update event and keeps its result in abstract state.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.perception import PointCloud
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageLabel16I, ImageRgba8U

from h2a_drake.planning.perception import (
    ObjectModel,
    PerceptionParams,
    PerceptionResult,
    depth_to_points,
    perceive,
    segment_by_labels,
)


@dc.dataclass
class PointCloudPerceptionParams:
    camera_names: list[str] = dc.field(default_factory=lambda: ["camera0"])
    #: (scenario object name, catalogue model) of each task object.
    objects: list[tuple[str, str]] = dc.field(default_factory=list)
    algorithm: PerceptionParams = dc.field(default_factory=PerceptionParams)
    #: Read the sim's label images: object name -> render label. None: geometric segmentation (default).
    privileged_labels: dict[str, int] | None = None
    use_rgb: bool = True
    #: The robot the self-filter removes (:mod:`h2a_drake.robots.kinds`), its base pose in W (None: identity)
    #: and the finger opening its model holds (None: the planning default); ``arm.state_estimated`` is [q; v]
    #: of its chain.
    robot: str = "panda"
    X_WBase: object = None
    finger_width: float | None = None


def declare_camera_inputs(system: LeafSystem, camera_names: list[str], *, rgb: bool = True,
                          labels: bool = False) -> list[dict]:
    """Declares each camera's input ports on ``system`` (``{name}.depth_image``, ``.X_WC``, ``.intrinsics``,
    optionally ``.rgb_image`` and the sim's ``sim.{name}.label_image``); returns them per camera as a dict."""
    cams = []
    for name in camera_names:
        ports = {
            "depth": system.DeclareAbstractInputPort(f"{name}.depth_image", AbstractValue.Make(ImageDepth32F())),
            "X_WC": system.DeclareAbstractInputPort(f"{name}.X_WC", AbstractValue.Make(RigidTransform())),
            "K": system.DeclareAbstractInputPort(f"{name}.intrinsics", AbstractValue.Make(CameraInfo(2, 2, np.pi / 2))),
        }
        if rgb:
            ports["rgb"] = system.DeclareAbstractInputPort(f"{name}.rgb_image", AbstractValue.Make(ImageRgba8U()))
        if labels:
            ports["label"] = system.DeclareAbstractInputPort(f"sim.{name}.label_image",
                                                             AbstractValue.Make(ImageLabel16I()))
        cams.append(ports)
    return cams


def camera_clouds(cams: list[dict], context, depth_min: float, depth_max: float) -> list[tuple]:
    """The cameras' depth images (ports of :func:`declare_camera_inputs`) back-projected into W: one
    (points (N,3), colours (N,3) in [0,1] or None) pair per camera."""
    clouds = []
    for ports in cams:
        depth = np.asarray(ports["depth"].Eval(context).data)[..., 0]
        K = ports["K"].Eval(context)
        X_WC = ports["X_WC"].Eval(context).GetAsMatrix4()
        rgb = np.asarray(ports["rgb"].Eval(context).data) if "rgb" in ports else None
        clouds.append(depth_to_points(depth, K.focal_x(), K.focal_y(), K.center_x(), K.center_y(), X_WC,
                                      depth_min, depth_max, rgb))
    return clouds


def _to_cloud(points: np.ndarray) -> PointCloud:
    pc = PointCloud(len(points))
    if len(points):
        pc.mutable_xyzs()[:] = np.asarray(points, np.float32).T
    return pc


class PointCloudPerception(LeafSystem):
    """Fuses the cameras' depth into world-frame clouds and finds the task objects.

    .. pydrake_system::

        name: PointCloudPerception
        input_ports:
        - camera0.depth_image
        - camera0.rgb_image
        - camera0.X_WC
        - camera0.intrinsics
        - sim.camera0.label_image (only with privileged_labels)
        - ...
        - arm.state_estimated
        output_ports:
        - scene_cloud
        - object_clouds
        - object_poses
        - perception

    - ``scene_cloud``: PointCloud, W, everything but the task objects (table, other obstacles);
    - ``object_clouds``: dict name -> (N,3) array, W; ``object_poses``: dict name -> RigidTransform X_WO;
    - ``perception``: the full :class:`~h2a_drake.planning.perception.PerceptionResult`.
    """

    def __init__(self, params: PointCloudPerceptionParams):
        super().__init__()
        from h2a_drake.planning.distance_field import self_filter_model

        self._params = params
        self._cams = declare_camera_inputs(self, params.camera_names, rgb=params.use_rgb,
                                           labels=params.privileged_labels is not None)
        from h2a_drake.robots.kinds import robot_dof

        self._dof = robot_dof(params.robot)
        self._state = self.DeclareVectorInputPort("arm.state_estimated", 2 * self._dof)
        self._models = [ObjectModel.from_catalogue(n, m, params.algorithm.model_points) for n, m in params.objects]
        # The robot's spheres for the self-filter (a robot-only planning world, built once).
        self._kin, self._spheres = self_filter_model(params.robot, params.X_WBase, params.finger_width)
        empty = PerceptionResult(np.zeros((0, 3)), None, {}, np.zeros((0, 3)))
        self._index = self.DeclareAbstractState(AbstractValue.Make(empty))
        self.DeclareStateOutputPort("perception", self._index)
        only_state = {self.abstract_state_ticket(self._index)}  # computed again only when the event has run
        self.DeclareAbstractOutputPort("scene_cloud", lambda: AbstractValue.Make(PointCloud()), self._CalcScene,
                                       prerequisites_of_calc=only_state)
        self.DeclareAbstractOutputPort("object_clouds", lambda: AbstractValue.Make({}), self._CalcObjects,
                                       prerequisites_of_calc=only_state)
        self.DeclareAbstractOutputPort("object_poses", lambda: AbstractValue.Make({}), self._CalcPoses,
                                       prerequisites_of_calc=only_state)
        self.DeclareForcedUnrestrictedUpdateEvent(self._UpdatePerception)

    def _result(self, context) -> PerceptionResult:
        return context.get_abstract_state(int(self._index)).get_value()

    def _UpdatePerception(self, context, state) -> EventStatus:
        p = self._params
        clouds = camera_clouds(self._cams, context, p.algorithm.depth_min, p.algorithm.depth_max)
        labels = []
        for ports in self._cams:
            if "label" in ports:
                d = np.asarray(ports["depth"].Eval(context).data, float)[..., 0]
                valid = np.isfinite(d) & (d > p.algorithm.depth_min) & (d < p.algorithm.depth_max)
                labels.append(np.asarray(ports["label"].Eval(context).data)[..., 0][valid])
        q = np.asarray(self._state.Eval(context))[:self._dof]
        centres = self._spheres.centres(self._kin.link_poses(q[None]))[0]
        result = perceive(clouds, self._models, p.algorithm, (centres, self._spheres.r))
        if p.privileged_labels is not None:
            pts = np.vstack([c[0] for c in clouds])
            seg = segment_by_labels(pts, np.concatenate(labels), p.privileged_labels)
            from h2a_drake.planning.perception import ObjectEstimate

            result.objects = {k: ObjectEstimate(k, np.eye(4), v.mean(axis=0) if len(v) else np.full(3, np.nan), v,
                                                float("nan"), 0.0) for k, v in seg.items()}
        state.get_mutable_abstract_state(int(self._index)).set_value(result)
        return EventStatus.Succeeded()

    def _CalcScene(self, context, output):
        r = self._result(context)
        if len(r.scene) and r.table is not None:
            from h2a_drake.planning.perception import above_table

            above = above_table(r.scene, r.table, self._params.algorithm.table_tolerance)
            pts = np.vstack([r.scene[~above], r.others])
        else:
            pts = r.others if len(r.others) else r.scene
        output.set_value(_to_cloud(pts))

    def _CalcObjects(self, context, output):
        output.set_value({k: v.points for k, v in self._result(context).objects.items()})

    def _CalcPoses(self, context, output):
        output.set_value({k: RigidTransform(v.X_WO) for k, v in self._result(context).objects.items()})
