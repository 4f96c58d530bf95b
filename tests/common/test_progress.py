"""Progress: a bar redrawn in place on a terminal, plain lines elsewhere, nothing when disabled."""

from __future__ import annotations

import io

import pytest

from graspstate.common.progress import Progress


def test_plain_lines_when_not_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GRASPSTATE_NO_PROGRESS", raising=False)
    out = io.StringIO()  # isatty() is False
    with Progress("eval", total=3, stream=out) as p:
        for name in ("a.mcap", "b.mcap", "c.mcap"):
            p.advance(detail=name)
    lines = out.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["eval: 1/3", "eval: 2/3", "eval: 3/3"]
    assert lines[-1].endswith("c.mcap") and "\r" not in out.getvalue()


def test_a_bar_redrawn_in_place_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GRASPSTATE_NO_PROGRESS", raising=False)
    out = io.StringIO()
    with Progress("Monte Carlo", total=4, stream=out, interactive=True) as p:
        p.advance(2)
        assert "[" + "#" * 12 + "-" * 12 + "] 2/4" in out.getvalue().split("\r")[-1]
        p.advance(2)
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n")  # start, two advances, one final newline
    assert "4/4" in text.split("\r")[-1]


def test_silent_when_disabled_or_asked_by_the_environment(
        monkeypatch: pytest.MonkeyPatch) -> None:
    out = io.StringIO()
    with Progress("x", total=2, stream=out, enabled=False) as p:
        p.advance()
    monkeypatch.setenv("GRASPSTATE_NO_PROGRESS", "1")
    with Progress("x", total=2, stream=out, interactive=True) as p:
        p.advance()
    assert out.getvalue() == "" and p.done == 1
    with pytest.raises(ValueError, match="total -1"):
        Progress("x", total=-1)
