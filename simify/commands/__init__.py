"""One module per ``simify`` sub-command (or small family of them), each with ``add_parser``."""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from types import ModuleType


def build_parser(modules: Iterable[ModuleType], description: str | None = None):
    """An argument parser of ``simify`` with the sub-commands of ``modules``, in that order."""
    parser = argparse.ArgumentParser(prog="simify", description=description)
    sub = parser.add_subparsers(dest="command", required=True)
    for module in modules:
        module.add_parser(sub)
    return parser
