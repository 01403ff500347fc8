"""Every number of the wire contract lives in protocols/icd.py: a scan of the product code
for ICD literals anywhere else, as tests/test_layers.py scans the imports.

What counts as an ICD literal (``ast``, nothing is imported):
- a baud rate or the CAN bit rate (1200 ... 115200, 500000), anywhere;
- ``10 / baud`` written out (``icd.t_byte(baud)``);
- an encoder's counts per revolution (200, 2048) bound to a name with "count" in it;
- 0.02 / 0.020, the control period and reply deadline, unless the line says
  ``# not ICD: what it is`` (a 2 % tolerance, a motor's time constant).
"""

from __future__ import annotations

import ast
from pathlib import Path

from tools.layers import PACKAGES, ROOT

RATES = {1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 500_000}
COUNTS = {200, 2048}
PERIOD = 0.02


def _bound_names(tree: ast.AST) -> dict[int, str]:
    """id(constant node) -> the name it is bound to (a default, a keyword, an assignment)."""
    out: dict[int, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.arguments):
            args = node.posonlyargs + node.args
            for a, d in zip(args[len(args) - len(node.defaults):], node.defaults, strict=True):
                out[id(d)] = a.arg
            for a, d in zip(node.kwonlyargs, node.kw_defaults, strict=True):
                if d is not None:
                    out[id(d)] = a.arg
        elif isinstance(node, ast.keyword) and node.arg:
            out[id(node.value)] = node.arg
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value:
            out[id(node.value)] = node.target.id
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                if isinstance(t, ast.Name):
                    out[id(node.value)] = t.id
        elif isinstance(node, ast.Dict):
            for k, v in zip(node.keys, node.values, strict=True):
                if isinstance(k, ast.Constant) and isinstance(k.value, str):
                    out[id(v)] = k.value
        elif isinstance(node, ast.Call):  # F((int,), 200, "pos") as a dict value
            for a in node.args:
                out.setdefault(id(a), "")
    return out


def literals(path: Path, text: str | None = None) -> list[str]:
    text = path.read_text() if text is None else text
    lines = text.splitlines()
    tree = ast.parse(text)
    bound = _bound_names(tree)
    parents: dict[int, str] = {}
    for node in ast.walk(tree):  # a call's arguments inherit the name its result is bound to
        if isinstance(node, ast.Call) and id(node) in bound:
            for a in node.args:
                parents[id(a)] = bound[id(node)]
    out = []
    for node in ast.walk(tree):
        where = f"{path}:{getattr(node, 'lineno', 0)}"
        if isinstance(node, ast.Constant) and type(node.value) in (int, float):
            v, line = node.value, lines[node.lineno - 1]
            name = bound.get(id(node)) or parents.get(id(node), "")
            if type(v) is int and v in RATES:
                out.append(f"{where}: {v} (a baud rate: protocols.icd.BAUD)")
            elif type(v) is int and v in COUNTS and "count" in name:
                out.append(f"{where}: {v} for {name} (protocols.icd.*COUNTS_PER_REV)")
            elif type(v) is float and v == PERIOD and "# not ICD" not in line:
                out.append(f"{where}: {v} (icd.PERIOD_S or REPLY_DEADLINE_S; or say "
                           f"'# not ICD: what it is')")
        elif (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div)
              and isinstance(node.left, ast.Constant) and node.left.value == 10
              and "baud" in ast.unparse(node.right)):
            out.append(f"{where}: 10 / {ast.unparse(node.right)} (protocols.icd.t_byte)")
    return out


def scan(root: Path) -> list[str]:
    found = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            if path.relative_to(root).as_posix() != "protocols/icd.py":
                found += literals(path.relative_to(root), path.read_text())
    return found


def test_no_icd_number_outside_icd_py():
    assert scan(ROOT) == []


def test_the_scan_finds_a_baud_rate_a_period_and_a_byte_time_added_anywhere(tmp_path):
    """The negative control: the same scan on a copy with ICD numbers written out."""
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    (tmp_path / "master" / "x.py").write_text(
        "def open_port(baud=9600):\n"
        "    t_byte = 10 / baud\n"
        "    period = 0.020\n"
        "    tolerance = 0.02  # not ICD: a 2 % band\n"
        "    return t_byte, period, tolerance\n")
    (tmp_path / "sim" / "y.py").write_text("def enc(counts_per_rev=200, pwm=200):\n"
                                           "    return {'counts_per_rev': 2048}\n")
    found = scan(tmp_path)
    assert len(found) == 5, found
    assert any("9600" in f and "x.py:1" in f for f in found)
    assert any("t_byte" in f for f in found)
    assert any("0.02" in f and "x.py:3" in f for f in found)
    assert not any("x.py:4" in f for f in found)  # the marked tolerance is not the period
    assert sum("y.py" in f for f in found) == 2  # the counts, not the PWM
