"""Carry a plan into motion on a Franka Panda: grasps, mplib plans, toppra timing, drivers.

:mod:`robot.grasps` samples antipodal grasps, :mod:`robot.motion` plans and times the eight
segments of a pick-and-place, :mod:`robot.drivers` executes them (``sim``, ``dry-run``,
``franka``) and :mod:`robot.executor` ties them together (``simify execute``). Imports only
``simify_gym`` (scene format, tasks).
"""
