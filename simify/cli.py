"""simify: one RGB-D view to a physics scene, the best arrangement found by search, executed.

Sub-commands: ``optimize ENV_ID`` (search an arrangement, write a plan and pictures),
``evaluate PLAN`` (score a plan over noisy rollouts), ``envs`` (list the env ids),
``check-scene DIR`` (validate a scene directory and build it once), ``random ENV_ID``
(score random arrangements: the paper's MeshGen-Rand baseline), ``real2sim INPUT --out DIR``
(an RGB-D capture to a scene directory), ``execute PLAN`` (carry a plan out with the Panda),
``run CAPTURE --out DIR`` (all of them, one after the other), ``calibrate board|table|hand-eye``
(the camera's pose in the world from an ArUco/ChArUco board: ``camera_pose.json``) and
``view DIR`` (any of their output folders in a 3D viewer in the browser).
"""

from __future__ import annotations

import argparse
import sys

from simify import commands
from simify.commands import calibrate, evaluate, execute, optimize, real2sim, run, scenes, view

#: The modules that add sub-commands, in the order ``simify --help`` lists them.
COMMAND_MODULES = (scenes, optimize, evaluate, real2sim, execute, run, calibrate, view)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``simify``."""
    return commands.build_parser(COMMAND_MODULES, description=__doc__.splitlines()[0])


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``simify`` console script."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
