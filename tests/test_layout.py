"""The package layout: imports point one way, from the bottom layer (core) to the apps (cli).

A module may import its own package and any package of a lower layer, never one above it
(read from every ``import`` statement, in functions too). The order is the data flow:
maths and datatypes, the arm, perception maths, the simulated sensor, the scene, the env, the
real arm, its twin, the controllers, RL training, evaluation, the command line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = (
    "core",
    "robot",
    "perception",
    "sensing",
    "scene",
    "envs",
    "real",
    "twin",
    "controllers",
    "calibration",
    "training",
    "evaluation",
    "cli",
)
# where each package lives in the checkout (controllers/, training/, evaluation/ install as
# inspect_env.controllers, inspect_env.training, inspect_env.evaluation)
FOLDERS = {name: ROOT / "inspect_env" / name for name in LAYERS}
FOLDERS.update({n: ROOT / n for n in ("controllers", "training", "evaluation")})


def _layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "inspect_env" or len(parts) < 2:
        return None
    return parts[1] if parts[1] in LAYERS else None


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return found


def test_every_layer_has_its_folder() -> None:
    assert all(folder.is_dir() for folder in FOLDERS.values())


@pytest.mark.parametrize("layer", LAYERS)
def test_no_module_imports_from_a_layer_above_its_own(layer: str) -> None:
    rank = LAYERS.index(layer)
    bad = []
    for path in sorted(FOLDERS[layer].rglob("*.py")):
        for line, name in _imports(path):
            other = _layer(name)
            if other is not None and LAYERS.index(other) > rank:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name} ({other})")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_nothing_imports_the_old_top_level_names() -> None:
    bad = []
    for path in sorted(ROOT.glob("*/**/*.py")):
        if ".venv" in path.parts or "build" in path.parts:
            continue
        for line, name in _imports(path):
            if name.split(".")[0] in ("controllers", "training", "evaluation"):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "import these as inspect_env.<name>:\n" + "\n".join(bad)


def test_every_package_is_installed():
    """A subpackage missing from pyproject's explicit list works from a checkout (editable
    install) and is absent from a wheel: every folder with an __init__.py must be listed."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {"inspect_env"} | {
        "inspect_env." + p.parent.name for p in (ROOT / "inspect_env").glob("*/__init__.py")
    }
    found |= {"inspect_env." + n for n in ("controllers", "training", "evaluation", "models")}
    assert found - listed == set(), f"add to [tool.setuptools] packages: {sorted(found - listed)}"
