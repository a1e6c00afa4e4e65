"""Where an object was lost: which objects touch the robot, sampled while the simulation executes a plan.

A task's success check sees only the end state ("the mug lies on the table"). :class:`HoldMonitor` samples,
every ``period`` simulated seconds, which of the plan's grasped objects touch robot geometry (signed distance
under ``touch_distance`` on the plant's geometry query, as the tasks judge touching) and the Executor's
segment then. Its :meth:`HoldMonitor.summary` says, per object, when the robot first and last touched it
and in which segments, so a failed trial's reason tells a mug that slid out of the hand during the carry
(last touched in ``carry_mug``) from one that fell off the branch after it was let go (last touched in
``open_hand`` or ``release_mug``).

It only evaluates the plant's geometry query: sampling changes nothing in the simulation.
"""

from __future__ import annotations

import numpy as np

from h2a_drake.robots.kinds import robot_model_instances
from h2a_drake.tasks.base import TOUCH_DISTANCE


class HoldMonitor:
    """Samples which of ``objects`` (model instance names in ``plant``) touch the robot (every robot kind's
    model instances, :func:`~h2a_drake.robots.kinds.robot_model_instances`)."""

    def __init__(self, plant, objects, touch_distance: float = TOUCH_DISTANCE):
        self._plant = plant
        self._touch = float(touch_distance)
        self.objects = [o for o in dict.fromkeys(objects) if plant.HasModelInstanceNamed(o)]
        robot = robot_model_instances(plant)

        def geometry_ids(instances):
            return {g for m in instances for b in plant.GetBodyIndices(m)
                    for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))}

        self._robot_ids = geometry_ids(robot)
        self._object_ids = {o: geometry_ids([plant.GetModelInstanceByName(o)]) for o in self.objects}
        self.times: list[float] = []
        self.segments: list[str] = []
        self.touching: list[frozenset] = []

    def sample(self, plant_context, t: float, segment: str) -> frozenset:
        """Records and returns the set of objects touching the robot at time ``t`` in Executor segment
        ``segment``."""
        query = self._plant.get_geometry_query_input_port().Eval(plant_context)
        now = set()
        if self.objects and self._robot_ids:
            for pair in query.ComputeSignedDistancePairwiseClosestPoints(self._touch):
                if pair.distance >= self._touch:
                    continue
                a, b = pair.id_A, pair.id_B
                if b in self._robot_ids:
                    a, b = b, a
                if a not in self._robot_ids:
                    continue
                now.update(o for o, ids in self._object_ids.items() if b in ids)
        self.times.append(float(t))
        self.segments.append(str(segment))
        self.touching.append(frozenset(now))
        return self.touching[-1]

    def summary(self) -> dict:
        """Per object: ``first_touch`` and ``last_touch`` (``{"t": s, "segment": name}``, None if never
        touched), ``left`` (the first sample after the last touch: when it was no longer in contact, None if
        it still is or never was) and ``touched_s`` (the sampled time in contact)."""
        out = {}
        t = np.asarray(self.times)
        dt = np.diff(t, append=t[-1]) if len(t) else t
        for o in self.objects:
            on = np.array([o in s for s in self.touching], bool)
            if not on.any():
                out[o] = {"first_touch": None, "last_touch": None, "left": None, "touched_s": 0.0}
                continue
            i, j = int(np.argmax(on)), int(len(on) - 1 - np.argmax(on[::-1]))
            at = (lambda k: {"t": round(float(t[k]), 3), "segment": self.segments[k]})
            out[o] = {"first_touch": at(i), "last_touch": at(j), "left": at(j + 1) if j + 1 < len(on) else None,
                      "touched_s": round(float(dt[on].sum()), 3)}
        return out

    def describe(self) -> str | None:
        """One line on the objects that were touched and then left the robot (None if none did)."""
        parts = []
        for o, s in self.summary().items():
            if s["left"] is not None:
                parts.append(f"the {o} last touched the robot at {s['last_touch']['t']:.2f} s "
                             f"(in {s['last_touch']['segment']})")
        return "; ".join(parts) or None
