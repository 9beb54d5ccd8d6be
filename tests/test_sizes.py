"""The project's size limits, so that a file keeps to one idea and a newcomer can read a part
whole: no module over 600 lines, no class over 400, no function whose code runs over 80 lines
(its docstring aside: the maths and the why are welcome), no module docstring over 40 lines
(results, seeds and before/after numbers belong in docs/ and the benchmarks' output).

Checked by reading the source with :mod:`ast`, over the three installed folders.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("mpc_track", "models", "services")
MAX_MODULE_LINES = 600
MAX_CLASS_LINES = 400
MAX_FUNCTION_LINES = 80
MAX_MODULE_DOCSTRING_LINES = 40


def sources() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py"))


def _docstring_node(body: list[ast.stmt]) -> ast.stmt | None:
    first = body[0] if body else None
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        return first
    return None


def function_code_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from the first statement after the docstring to the function's last line."""
    body = node.body
    if _docstring_node(body) is not None and len(body) > 1:
        body = body[1:]
    return node.end_lineno - body[0].lineno + 1


def oversized(path: Path, root: Path = ROOT) -> list[str]:
    """What in ``path`` exceeds a limit, one line each (empty: nothing)."""
    text = path.read_text(encoding="utf-8")
    tree = ast.parse(text)
    where = path.relative_to(root).as_posix()
    found = []
    lines = len(text.splitlines())
    if lines > MAX_MODULE_LINES:
        found.append(f"{where}: {lines} lines (at most {MAX_MODULE_LINES})")
    doc = _docstring_node(tree.body)
    if doc is not None and doc.end_lineno - doc.lineno + 1 > MAX_MODULE_DOCSTRING_LINES:
        found.append(f"{where}: module docstring of {doc.end_lineno - doc.lineno + 1} lines "
                     f"(at most {MAX_MODULE_DOCSTRING_LINES})")
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > MAX_CLASS_LINES:
            found.append(f"{where}:{node.lineno}: class {node.name} of {node.end_lineno - node.lineno + 1} lines "
                         f"(at most {MAX_CLASS_LINES})")
        elif (isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
              and function_code_lines(node) > MAX_FUNCTION_LINES):
            found.append(f"{where}:{node.lineno}: {node.name} has {function_code_lines(node)} lines of code "
                         f"(at most {MAX_FUNCTION_LINES})")
    return found


def test_the_checker_sees_what_it_measures(tmp_path):
    """A known geometry: a 90-line function (docstring aside) and a 45-line module docstring."""
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES + 10))
    doc = "\n".join("text" for _ in range(MAX_MODULE_DOCSTRING_LINES + 3))
    path = tmp_path / "probe.py"
    path.write_text(f'"""{doc}\n"""\n\n\ndef long():\n    """Docstring,\n    not code."""\n{body}\n\n\n'
                    f'def short():\n    """{doc}"""\n    return 1\n', encoding="utf-8")
    found = oversized(path, tmp_path)
    assert len(found) == 2
    assert "module docstring of 44 lines" in found[0]
    assert "long has 90 lines of code" in found[1]


@pytest.mark.parametrize("path", sources(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_sizes_are_within_the_limits(path):
    assert oversized(path) == []
