"""The layers of docs/design.md hold: each package imports only the packages below it, and the
lower layers load without the heavy libraries of the upper ones.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Package -> the project packages it may import (docs/design.md, "Layers").
ALLOWED = {
    "simify_scene": set(),
    "simify_gym": {"simify_scene"},
    "optim": {"simify_scene"},
    "real2sim": {"simify_scene"},
    # Perception registers meshes with real2sim's ICP; the sim driver and the scores simulate.
    "robot": {"simify_scene", "real2sim", "simify_gym"},
    "simify": {"simify_scene", "simify_gym", "optim", "real2sim", "robot"},
}


def imported_packages(path: Path) -> dict[str, int]:
    """Project packages a module imports (absolute imports), each with its first line."""
    found: dict[str, int] = {}
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top in ALLOWED:
                found.setdefault(top, node.lineno)
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_the_layers_below(package):
    wrong = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for other, line in imported_packages(path).items():
            if other != package and other not in ALLOWED[package]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {other}")
    assert not wrong, "\n".join(wrong)


def loaded_after(statement: str) -> set[str]:
    """Top-level modules in ``sys.modules`` after ``statement`` in a fresh interpreter."""
    tops = "sorted({m.split('.')[0] for m in sys.modules})"
    code = f"import sys; {statement}; print(' '.join({tops}))"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    return set(done.stdout.split())


HEAVY = {"mani_skill", "sapien", "torch", "mplib", "ray"}


def test_the_scene_contract_loads_without_simulation_or_torch():
    modules = [p.stem for p in (ROOT / "simify_scene").glob("*.py") if p.stem != "__init__"]
    loaded = loaded_after("; ".join(f"import simify_scene.{m}" for m in modules))
    assert not loaded & HEAVY, sorted(loaded & HEAVY)
    assert not loaded & (set(ALLOWED) - {"simify_scene"})


def test_real2sim_loads_without_maniskill():
    statement = (
        "import real2sim, real2sim.pipeline, real2sim.segmentation, real2sim.completion,"
        " real2sim.export, real2sim.report, real2sim.registration"
    )
    loaded = loaded_after(statement)
    assert not loaded & HEAVY, sorted(loaded & HEAVY)
    assert "simify_gym" not in loaded


def test_optim_loads_without_the_envs():
    loaded = loaded_after("import optim")
    assert not loaded & {"simify_gym", "mani_skill", "sapien", "real2sim", "robot", "simify"}
