"""The robot emulator: a UR controller stand-in for any described arm (UR5e, iiwa).

It serves RTDE, the dashboard and the script port as a real UR controller does
(:mod:`robot_emulator.server`, :mod:`robot_emulator.ports`) around a pure arm
model (:mod:`robot_emulator.arm`, :mod:`robot_emulator.kinematics`), runs the
programs it emulates, and measures the ground-truth clearance to the obstacles
(:mod:`robot_emulator.clearance`). Start it with ``python -m robot_emulator``;
``docs/emulator.md`` describes what it emulates.
"""
