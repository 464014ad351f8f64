"""The benchmark scripts' section writer: each script owns one section of docs/BENCHMARKS.md."""

from __future__ import annotations

from pathlib import Path

import pytest

from msv_tools.benchmarks import emit_section, write_section


def test_sections_are_replaced_whole_and_others_kept(tmp_path: Path) -> None:
    md = tmp_path / "BENCHMARKS.md"
    write_section("a", "## A\n\nfirst", md)
    assert md.read_text().startswith("# Benchmarks\n")  # a new file gets the header
    write_section("b", "## B\n\nsecond", md)
    write_section("a", "## A\n\nrerun\n\n", md)
    text = md.read_text()
    assert "first" not in text and text.count("<!-- BEGIN a -->") == 1
    assert text.index("rerun") < text.index("second")  # replaced in place, not appended
    assert "<!-- BEGIN a -->\n## A\n\nrerun\n<!-- END a -->\n" in text  # trailing blank lines stripped


def test_emit_prints_and_writes_only_when_asked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    md = tmp_path / "BENCHMARKS.md"
    assert emit_section("s", ["## S", "", "| x |"], write=False, path=md) == "## S\n\n| x |"
    assert not md.exists()
    assert capsys.readouterr().out == "## S\n\n| x |\n"
    emit_section("s", "## S\n\none text", path=md)
    assert "<!-- BEGIN s -->\n## S\n\none text\n<!-- END s -->" in md.read_text()
