"""Regenerate the shipped built-in scenes: ``python -m simify_gym.builtin [OUT_DIR]``."""

import sys
from pathlib import Path

from simify_gym.builtin import generate_all

root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "scenes"
for path in generate_all(root):
    print(path)
