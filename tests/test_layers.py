"""The layers import one way (docs/architecture.md): twfbip_jax <- sysid <- experiments <- twfbip_cli."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
# What each package may not import.
FORBIDDEN = {
    "twfbip_jax": {"sysid", "experiments", "twfbip_cli"},
    "sysid": {"experiments", "twfbip_cli"},
    "experiments": {"twfbip_cli"},
}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_run_one_way(package):
    bad = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        wrong = _imports(path) & FORBIDDEN[package]
        if wrong:
            bad[str(path.relative_to(ROOT))] = sorted(wrong)
    assert not bad, f"imports against the layering: {bad}"


def test_command_line_parsing_only_in_twfbip_cli():
    users = [str(p.relative_to(ROOT)) for pkg in FORBIDDEN for p in (ROOT / pkg).rglob("*.py")
             if "argparse" in _imports(p)]
    assert not users, f"argparse outside twfbip_cli: {users}"
