"""The station against hardware: the same port contract over LCM, and a simulation that speaks only LCM.

* :mod:`~h2a_drake.hardware.station`: ``MakeHardwareStation``, what ``MakeStation`` builds for a scenario
  whose ``backend`` is ``!Hardware``: the arm through drake-franka-driver's Panda messages, the hand through
  that driver's Panda-hand (Schunk WSG) messages, cameras through ``lcmt_image_array`` or pyrealsense2, and
  the safety layer (:mod:`~h2a_drake.hardware.safety`) between ``arm.position`` and the wire.
* :mod:`~h2a_drake.hardware.sim_robot`: ``MakeSimRobot``, the simulation station wrapped so that it speaks
  only those messages (Drake's ``examples/hardware_sim`` is the precedent); ``h2a sim-robot`` runs it.
* :mod:`~h2a_drake.hardware.run`: both ends in one process over a ``memq://`` LCM, stepped in lockstep.
* :mod:`~h2a_drake.hardware.messages`: the arm command publisher and the hand command mapping.
* :mod:`~h2a_drake.hardware.lcm_bus`: LCM construction and lockstep stepping.
"""

LOGGER_NAME = "h2a_drake.hardware"
