"""PrepareTable: put the bowl onto the plate, then the cookie box onto (into) the bowl.

Scene objects by role: ``plate`` (the first target), ``bowl`` (tool of the first stack, target of the
second), ``cookie_box`` (tool of the second stack); any further object (e.g. a welded kettle) is context.

Success, judged on the plant state ``settle_time_s`` (2 s) after the last release:

- the bowl stands upright on the plate: it touches the plate and not the table or floor, its bottom centre
  lies over the plate's flat part, its axis is within ``MAX_BOWL_TILT_DEG`` of vertical;
- the cookie box rests on/in the bowl: it touches the bowl and neither the table, the floor nor the plate,
  and its centre of mass lies within the bowl's rim radius;
- nothing is held: no robot geometry touches the bowl or the box;
- both are at rest (speeds below ``MAX_LINEAR_SPEED`` / ``MAX_ANGULAR_SPEED``).

"Touches" means a signed distance below ``CONTACT_DISTANCE`` between collision geometries of the two
bodies (a geometric test, so it also holds on states staged directly in the plant, without a step); the
plant context must belong to a diagram context in which the plant's geometry query port is connected.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from h2a_drake.config import Scenario
from h2a_drake.errors import H2AError
from h2a_drake.tasks.base import TABLE_TOP_Z, Outcome, Phase, PhaseType, Task

#: Two bodies "touch" when some pair of their collision geometries is closer than this (m).
CONTACT_DISTANCE = 0.002
#: The bowl must stand within this angle of upright (deg).
MAX_BOWL_TILT_DEG = 12.0
#: "At rest": body speeds below these (m/s, rad/s).
MAX_LINEAR_SPEED = 0.02
MAX_ANGULAR_SPEED = 0.3


class PrepareTable(Task):
    name = "prepare_table"
    skeleton = (
        Phase("reach_bowl", PhaseType.FREE),
        Phase("grasp_bowl", PhaseType.AGENT_OBJECT, ("bowl",)),
        Phase("place_bowl", PhaseType.OBJECT_OBJECT, ("bowl", "plate")),
        Phase("reach_box", PhaseType.FREE),
        Phase("grasp_box", PhaseType.AGENT_OBJECT, ("cookie_box",)),
        Phase("place_box", PhaseType.OBJECT_OBJECT, ("cookie_box", "bowl")),
    )
    plate = "plate"
    bowl = "bowl"
    box = "cookie_box"

    def in_hand_looks(self) -> tuple[str, ...]:
        """The bowl's carry: pinched by its rim, the bowl swings 20° (the standard bowl) to 50° (the wide one)
        about the pinch as it is lifted, and its far rim, 5–8 cm lower than planned, swept the cookie box over
        on the way to the plate (S2 seeds 100 and 104). The look after the lift measures where it hangs and the
        carry is planned with it."""
        return ("carry_bowl",)

    # ---- success ------------------------------------------------------------------------------------
    def check_success(self, plant: MultibodyPlant, plant_context, scenario: Scenario) -> Outcome:
        from h2a_drake.assets.objects import object_info

        plate = _object_body(plant, self.plate)
        bowl = _object_body(plant, self.bowl)
        box = _object_body(plant, self.box)
        info_plate = object_info(scenario.object(self.plate).model)
        info_bowl = object_info(scenario.object(self.bowl).model)

        X_WP = plate.EvalPoseInWorld(plant_context)
        X_WB = bowl.EvalPoseInWorld(plant_context)
        X_WX = box.EvalPoseInWorld(plant_context)
        touching = _touching_pairs(plant, plant_context, scenario, CONTACT_DISTANCE)

        def touches(body, group: str) -> bool:
            return group in touching.get(body.index(), set())

        p_PB = X_WP.inverse().multiply(X_WB.translation())
        bowl_tilt = float(np.degrees(np.arccos(np.clip(X_WB.rotation().matrix()[2, 2], -1.0, 1.0))))
        p_BXcm = X_WB.inverse().multiply(X_WX.multiply(box.CalcCenterOfMassInBodyFrame(plant_context)))
        v_bowl = bowl.EvalSpatialVelocityInWorld(plant_context)
        v_box = box.EvalSpatialVelocityInWorld(plant_context)
        details = {
            "bowl_in_plate": [round(float(v), 4) for v in p_PB],
            "bowl_tilt_deg": round(bowl_tilt, 2),
            "box_com_in_bowl": [round(float(v), 4) for v in p_BXcm],
            "box_z": round(float(X_WX.translation()[2]), 4),
            "bowl_touches": sorted(touching.get(bowl.index(), set())),
            "box_touches": sorted(touching.get(box.index(), set())),
            "bowl_speed": round(float(np.linalg.norm(v_bowl.translational())), 4),
            "box_speed": round(float(np.linalg.norm(v_box.translational())), 4),
            "bowl_spin": round(float(np.linalg.norm(v_bowl.rotational())), 4),
            "box_spin": round(float(np.linalg.norm(v_box.rotational())), 4),
        }

        # The bowl on the plate.
        for support in ("table", "floor"):
            if touches(bowl, support):
                return Outcome(False, f"bowl_not_on_plate: the bowl touches the {support}", details)
        if not touches(bowl, self.plate):
            return Outcome(False, "bowl_not_on_plate: the bowl does not touch the plate", details)
        if np.hypot(p_PB[0], p_PB[1]) > info_plate.inner_radius:
            return Outcome(False, f"bowl_not_on_plate: its centre is {np.hypot(p_PB[0], p_PB[1]):.3f} m off the "
                           f"plate's centre (flat part {info_plate.inner_radius:.3f} m)", details)
        if bowl_tilt > MAX_BOWL_TILT_DEG:
            return Outcome(False, f"bowl_not_upright: tilted {bowl_tilt:.1f} deg", details)

        # The box on/in the bowl.
        if touches(box, "table") or touches(box, "floor") or X_WX.translation()[2] < TABLE_TOP_Z - 0.05:
            return Outcome(False, "box_dropped: the cookie box lies on the table or the floor", details)
        if not touches(box, self.bowl):
            return Outcome(False, "box_not_on_bowl: the cookie box does not touch the bowl", details)
        if touches(box, self.plate):
            return Outcome(False, "box_not_on_bowl: the cookie box leans on the plate", details)
        if np.hypot(p_BXcm[0], p_BXcm[1]) > info_bowl.inner_radius:
            return Outcome(False, "box_not_on_bowl: the cookie box's centre of mass is outside the bowl's rim",
                           details)

        # Released and at rest.
        for body, name in ((bowl, "bowl"), (box, "cookie_box")):
            if touches(body, "robot"):
                return Outcome(False, f"still_grasped: the robot touches the {name}", details)
        if max(details["bowl_speed"], details["box_speed"]) > MAX_LINEAR_SPEED or \
                max(details["bowl_spin"], details["box_spin"]) > MAX_ANGULAR_SPEED:
            return Outcome(False, "still_moving: the stack is not at rest", details)
        return Outcome(True, "success", details)


def _object_body(plant: MultibodyPlant, name: str):
    return plant.GetBodyByName("body", plant.GetModelInstanceByName(name))


def _touching_pairs(plant: MultibodyPlant, plant_context, scenario: Scenario, max_distance: float) -> dict:
    """body index -> names of what it touches: scenario objects by name, the world's ``table`` and
    ``floor`` (by geometry name; other world geometry is ``world``), and ``robot`` (every other body)."""
    port = plant.get_geometry_query_input_port()
    if not port.HasValue(plant_context):
        raise H2AError("PrepareTable.check_success needs the plant context of a diagram (station) context: "
                       "its geometry query input port is not connected")
    query = port.Eval(plant_context)
    inspector = query.inspector()
    world = plant.world_body().index()
    objects = {o.name for o in scenario.objects}

    def group(geometry_id) -> tuple[int, str]:
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(geometry_id))
        if body.index() == world:
            name = inspector.GetName(geometry_id)
            return world, "floor" if name.endswith("floor") else "table" if name.endswith("table") else "world"
        instance_name = plant.GetModelInstanceName(body.model_instance())
        return body.index(), instance_name if instance_name in objects else "robot"

    out: dict = {}
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance):
        (ia, na), (ib, nb) = group(pair.id_A), group(pair.id_B)
        out.setdefault(ia, set()).add(nb)
        out.setdefault(ib, set()).add(na)
    return out
