"""PourInBowl: pick up a container holding small spheres and pour them into a bowl.

Success: at least ``task_params.success_fraction`` (0.8) of the spheres end inside the bowl (radially
within its inner radius, above its bottom and below its rim), judged on the final plant state.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import AddContactMaterial, ProximityProperties, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia, UnitInertia

from h2a_drake.config import Scenario
from h2a_drake.tasks.base import Outcome, Phase, PhaseType, Task

PARTICLE_PREFIX = "particle"


class PourInBowl(Task):
    name = "pour_in_bowl"
    skeleton = (
        Phase("reach", PhaseType.FREE),
        Phase("grasp", PhaseType.AGENT_OBJECT, ("container",)),
        Phase("pour", PhaseType.OBJECT_OBJECT, ("container", "bowl")),
    )
    tool = "container"
    target = "bowl"

    def releases(self) -> dict[str, bool]:
        return {"pour": False}  # keep holding the container after pouring

    def opening_clearance(self, scenario: Scenario) -> dict[str, float]:
        # The spheres leave over the rim: the hand keeps a sphere's diameter clear above the opening. Measured
        # (session 6, PourInBowl S1/S2, a Franka top grasp): a palm 0.1-1.1 cm above the cloud's top kept
        # 10-23 of 16-24 spheres in the cup (5 trials); at 1.35-1.5 cm the cup poured (3).
        return {"grasp": 2.0 * float(scenario.task_params.particle_radius)}

    def pour_tilts(self, scenario: Scenario) -> dict[str, float]:
        # The spheres roll out once the cup's wall slopes down to the rim: past 90°. Measured (session 10,
        # seeds 100-105): pours planned to 89-123° poured (two at 89-90°); one planned to 81-85° kept all 20.
        return {"pour": 90.0}

    # ---- scene -------------------------------------------------------------------------------------
    def add_extra_models(self, plant: MultibodyPlant, scenario: Scenario) -> None:
        p = scenario.task_params
        if not 1 <= p.num_particles <= 60:
            raise ValueError(f"num_particles must be in 1..60, got {p.num_particles}")
        instance = plant.AddModelInstance("particles")
        props = ProximityProperties()
        AddContactMaterial(friction=CoulombFriction(0.3, 0.3), properties=props)
        inertia = SpatialInertia(p.particle_mass, np.zeros(3), UnitInertia.SolidSphere(p.particle_radius))
        for i in range(p.num_particles):
            body = plant.AddRigidBody(f"{PARTICLE_PREFIX}{i}", instance, inertia)
            plant.RegisterCollisionGeometry(body, RigidTransform(), Sphere(p.particle_radius), "collision", props)
            plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(p.particle_radius), "visual",
                                         [0.9, 0.25, 0.2, 1.0])

    def particle_offsets(self, scenario: Scenario) -> np.ndarray:
        """(N,3) sphere centres in the container's frame: hexagonal layers resting on its inner bottom."""
        from h2a_drake.assets.objects import object_info

        info = object_info(scenario.object(self.tool).model)
        r = scenario.task_params.particle_radius
        n = scenario.task_params.num_particles
        usable = info.inner_radius - r - 0.002
        if usable < 0:
            raise ValueError(f"spheres of radius {r} do not fit in {info.name}")
        layer = [np.zeros(2)]
        ring = usable if usable < 2.05 * r else min(usable, 2.05 * r)
        k = max(1, int(np.floor(2 * np.pi * ring / (2.05 * r)))) if ring > 0 else 0
        layer += [ring * np.array([np.cos(a), np.sin(a)]) for a in np.arange(k) * 2 * np.pi / max(k, 1)]
        layer = np.array(layer)
        num_layers = int(np.ceil(n / len(layer)))
        z0 = info.bottom_thickness + r + 0.001
        pts = []
        for j in range(num_layers):
            rot = np.pi / max(k, 1) * j  # stagger layers
            c, s = np.cos(rot), np.sin(rot)
            xy = layer @ np.array([[c, s], [-s, c]])
            z = z0 + j * 2.05 * r
            pts.append(np.column_stack([xy, np.full(len(xy), z)]))
        pts = np.concatenate(pts)[:n]
        if pts[:, 2].max() + r > info.rim_height:
            raise ValueError(f"{n} spheres of radius {r} overflow {info.name}")
        return pts

    def set_extra_default_poses(self, plant, scenario, X_WO, seed) -> None:
        X_WC = X_WO[self.tool]
        for i, p_CP in enumerate(self.particle_offsets(scenario)):
            body = plant.GetBodyByName(f"{PARTICLE_PREFIX}{i}")
            plant.SetDefaultFloatingBaseBodyPose(body, RigidTransform(X_WC.multiply(p_CP)))

    # ---- success ------------------------------------------------------------------------------------
    def particle_positions(self, plant: MultibodyPlant, plant_context, scenario: Scenario) -> np.ndarray:
        n = scenario.task_params.num_particles
        return np.array([plant.GetBodyByName(f"{PARTICLE_PREFIX}{i}").EvalPoseInWorld(plant_context).translation()
                         for i in range(n)])

    def inside_bowl(self, p_WP: np.ndarray, X_WB: RigidTransform, scenario: Scenario) -> np.ndarray:
        """(N,) bool: sphere centres inside the bowl's inner volume."""
        from h2a_drake.assets.objects import object_info

        return inside_volume(p_WP, X_WB, object_info(scenario.object(self.target).model))

    def check_success(self, plant: MultibodyPlant, plant_context, scenario: Scenario) -> Outcome:
        bowl = plant.GetBodyByName("body", plant.GetModelInstanceByName(self.target))
        X_WB = bowl.EvalPoseInWorld(plant_context)
        p_WP = self.particle_positions(plant, plant_context, scenario)
        inside = self.inside_bowl(p_WP, X_WB, scenario)
        fraction = float(inside.mean())
        needed = scenario.task_params.success_fraction
        details = {"in_bowl": int(inside.sum()), "total": int(len(inside)), "fraction": fraction}
        if fraction >= needed:
            return Outcome(True, "success", details)
        from h2a_drake.assets.objects import object_info

        container = plant.GetBodyByName("body", plant.GetModelInstanceByName(self.tool))
        X_WC = container.EvalPoseInWorld(plant_context)
        still_in_container = inside_volume(p_WP, X_WC, object_info(scenario.object(self.tool).model))
        details["in_container"] = int(still_in_container.sum())
        reason = "not_poured" if still_in_container.mean() > 0.5 else "spilled"
        return Outcome(False, f"{reason}: {inside.sum()}/{len(inside)} spheres in the bowl (need {needed:.0%})",
                       details)



def inside_volume(p_WP: np.ndarray, X_WO: RigidTransform, info) -> np.ndarray:
    """(N,) bool: points inside the inner volume of an open container (cup or bowl) at pose ``X_WO``."""
    p_OP = X_WO.inverse().multiply(np.asarray(p_WP, float).T).T
    radial = np.linalg.norm(p_OP[:, :2], axis=1)
    return (radial < info.inner_radius) & (p_OP[:, 2] > info.bottom_thickness - 0.005) & (p_OP[:, 2] < info.rim_height)
