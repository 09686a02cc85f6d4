"""STYLE.md's dependency direction: perception and reach never import the simulator."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE = [ROOT / "perception", ROOT / "quadwbg_ms" / "reach"]
SIMULATOR = ("sapien", "mani_skill")


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("folder", PURE, ids=lambda p: p.name)
def test_no_simulator_imports(folder):
    for path in folder.rglob("*.py"):
        bad = {m for m in imported_modules(path) if m.split(".")[0] in SIMULATOR}
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_perception_imports_without_the_simulator():
    code = ("import sys; sys.modules['sapien'] = None; sys.modules['mani_skill'] = None; "
            "import quadwbg_ms.perception, quadwbg_ms.reach; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
