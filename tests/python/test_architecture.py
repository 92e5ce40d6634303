"""The architecture's rules, checked on the source: no dependency cycles among the Rust
modules (tests/architecture/module_graph.py), and docs that describe the product, not its
development history."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _module_graph():
    spec = importlib.util.spec_from_file_location("module_graph", ROOT / "tests" / "architecture" / "module_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_no_cycles_among_the_rust_modules(capsys):
    assert _module_graph().main([]) == 0, capsys.readouterr().out


def test_the_checker_finds_a_cycle(tmp_path):
    mg = _module_graph()
    (tmp_path / "lib.rs").write_text("pub mod a;\npub mod b;\npub mod c;\n")
    (tmp_path / "a.rs").write_text("use crate::b::B;\npub struct A;\n")
    (tmp_path / "b.rs").write_text("pub struct B;\nfn f() { let _ = crate::c::C; }\n")
    (tmp_path / "c.rs").write_text("use super::a::A;\npub struct C;\n#[cfg(test)]\nmod tests { use crate::b::B; }\n")
    assert mg.cycles(mg.graph(tmp_path)) == [[("a",), ("b",), ("c",)]]
    (tmp_path / "c.rs").write_text("pub struct C;\n#[cfg(test)]\nmod tests { use crate::a::A; }\n")
    assert mg.cycles(mg.graph(tmp_path)) == []  # tests may use anything
    # Between top-level modules: x/p.rs -> y, y.rs -> x/q.rs is no cycle among files, but one
    # between x and y.
    (tmp_path / "lib.rs").write_text("pub mod x;\npub mod y;\n")
    for f in ("a.rs", "b.rs", "c.rs"):
        (tmp_path / f).unlink()
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "mod.rs").write_text("pub mod p;\npub mod q;\n")
    (tmp_path / "x" / "p.rs").write_text("use crate::y::Y;\n")
    (tmp_path / "x" / "q.rs").write_text("pub struct Q;\n")
    (tmp_path / "y.rs").write_text("use crate::x::q::Q;\npub struct Y;\n")
    files = mg.graph(tmp_path)
    assert mg.cycles(files) == []
    assert mg.cycles(mg.top_level(files)) == [[("x",), ("y",)]]


def test_docs_hold_no_development_history():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    pattern = re.compile(r"session [0-9]|issue [0-9]", re.I)
    hits = [f"{f.relative_to(ROOT)}:{i + 1}: {line.strip()}" for f in files
            for i, line in enumerate(f.read_text().splitlines()) if pattern.search(line)]
    assert hits == [], hits


def test_the_architecture_picture_names_code_that_exists(tmp_path):
    spec = importlib.util.spec_from_file_location("arch_fig", ROOT / "docs" / "figures" / "architecture.py")
    fig = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fig)
    missing = [m for m in fig.modules() if not (ROOT / m).exists()]
    assert missing == [], missing
    assert {a for a, *_ in fig.FLOW} | {b for _, b, *_ in fig.FLOW} <= set(fig.STAGES)
    out = fig.draw(tmp_path / "a.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
