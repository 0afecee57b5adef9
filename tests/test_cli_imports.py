"""`vlascope --help` (and each command's --help) loads none of the heavy stacks; the
package's subpackages import each other one way only."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import vlascope_gym

HEAVY = ("cv2", "torch", "sklearn", "h5py", "mujoco", "scipy", "robosuite", "onnxruntime")
PROBE = """
import sys
from vlascope_gym import cli
try:
    cli.main({argv!r})
except SystemExit:
    pass
print("loaded:" + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize("argv", [["--help"], ["collect", "--help"], ["evaluate", "--help"]])
def test_help_imports_no_heavy_stack(argv):
    code = PROBE.format(argv=argv, heavy=HEAVY)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "usage: vlascope" in done.stdout
    assert done.stdout.splitlines()[-1] == "loaded:", f"vlascope {' '.join(argv)} imported"


def test_the_vlascope_entry_point_prints_every_command():
    done = subprocess.run(
        [sys.executable, "-m", "vlascope_gym.cli", "--help"], capture_output=True, text=True
    )
    assert done.returncode == 0
    for name in ("collect", "train", "evaluate", "demo", "gallery", "bench"):
        assert name in done.stdout


def _unit_graph() -> dict[str, set[str]]:
    """Subpackage (or root module) -> those it imports, module level or inside functions."""
    root = Path(vlascope_gym.__file__).parent
    edges: dict[str, set[str]] = {}
    for path in root.rglob("*.py"):
        src = path.relative_to(root).parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                parts = name.split(".")
                if parts[0] == "vlascope_gym" and len(parts) > 1 and parts[1] != src:
                    edges.setdefault(src, set()).add(parts[1])
    return edges


def test_no_two_subpackages_import_each_other():
    edges = _unit_graph()

    def reaches(a: str, b: str) -> bool:
        seen, todo = set(), [a]
        while todo:
            u = todo.pop()
            if u == b:
                return True
            if u not in seen:
                seen.add(u)
                todo.extend(edges.get(u, ()))
        return False

    cycles = sorted({tuple(sorted((a, b))) for a in edges for b in edges[a] if reaches(b, a)})
    assert cycles == [], f"import cycles between {cycles}"
