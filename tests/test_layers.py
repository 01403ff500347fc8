"""The layers hold: no module imports from a layer above its own (tools/layers.py says
which), and the scan that says so sees every kind of import."""

from __future__ import annotations

from tools import layers


def test_no_import_runs_up_a_layer():
    assert layers.violations() == []


def test_the_scan_sees_relative_function_level_and_upward_imports(tmp_path, monkeypatch):
    """The check can fail: a master module that imports the simulator inside a function,
    and a relative import from a bench module up into the CLI, are both reported."""
    for pkg in layers.PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "tools" / "bench").mkdir()
    (tmp_path / "tools" / "bench" / "__init__.py").write_text("")
    (tmp_path / "tools" / "cli").mkdir()
    (tmp_path / "tools" / "cli" / "__init__.py").write_text("")
    (tmp_path / "master" / "x.py").write_text("def f():\n    from sim import Simulator\n")
    (tmp_path / "tools" / "bench" / "y.py").write_text("from ..cli import main\n")
    (tmp_path / "protocols" / "z.py").write_text("from . import board1\n")
    (tmp_path / "sim" / "w.py").write_text("import protocols.numeric\n")  # downward: fine
    monkeypatch.setattr(layers, "ROOT", tmp_path)
    v = layers.violations()
    assert len(v) == 2
    assert "master.x imports sim" in v[0] or "master.x imports sim" in v[1]
    assert any("tools.bench.y imports tools.cli" in s for s in v)
    assert ("protocols/z.py", 1, "protocols.z", "protocols.board1") in set(layers.edges())
