"""The layout contract: no module over ~400 lines, no function body over ~60 lines (signatures, such as the CLI's
option lists, do not count). ``python tests/test_layout.py [PATH]`` lists the offenders."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dlnet_cli"
MAX_MODULE_LINES = 400
MAX_FUNCTION_LINES = 60


def module_sizes(root: Path = PACKAGE) -> dict[str, int]:
    """Lines of every module under ``root``."""
    return {str(p.relative_to(root.parent)): len(p.read_text().splitlines()) for p in sorted(root.rglob("*.py"))}


def function_sizes(root: Path = PACKAGE) -> dict[str, int]:
    """Body lines (first statement after the docstring to the last line) of every function under ``root``."""
    sizes: dict[str, int] = {}
    for p in sorted(root.rglob("*.py")):
        tree = ast.parse(p.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                body = node.body
                if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                    body = body[1:]  # the docstring
                key = f"{p.relative_to(root.parent)}:{node.lineno} {node.name}"
                sizes[key] = body[-1].end_lineno - body[0].lineno + 1
    return sizes


def test_no_module_over_the_limit() -> None:
    big = {k: v for k, v in module_sizes().items() if v > MAX_MODULE_LINES}
    assert not big, f"modules over {MAX_MODULE_LINES} lines: {big}"


def test_no_function_over_the_limit() -> None:
    long = {k: v for k, v in function_sizes().items() if v > MAX_FUNCTION_LINES}
    assert not long, f"function bodies over {MAX_FUNCTION_LINES} lines: {long}"


if __name__ == "__main__":
    root = Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else PACKAGE
    for k, v in module_sizes(root).items():
        if v > MAX_MODULE_LINES:
            print(f"module   {v:5d}  {k}")
    for k, v in function_sizes(root).items():
        if v > MAX_FUNCTION_LINES:
            print(f"function {v:5d}  {k}")
