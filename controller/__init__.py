"""The controller: the PC side of the loop, avoiding obstacles on a robot arm.

It reads the arm's state over RTDE (:mod:`controller.rtde_link`), the obstacles
from the feed over zenoh (:mod:`controller.obstacle_subscriber`) and, in a cell,
the other arms' capsules (:mod:`controller.arm_link`); every 2 ms cycle an
avoidance strategy (:mod:`controller.strategies`, ``docs/strategies.md``) turns
the task and the distances (:mod:`controller.geometry`) into joint velocities,
sent back to the arm over RTDE. Start it with ``python -m controller``.
"""
