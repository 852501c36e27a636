"""Progress of long work on stderr (qcar_id._progress.Steps): one line per finished step
when stderr is not a terminal, a rich bar redrawn in place (and gone at the end) on one."""

from __future__ import annotations

import io
import re

import pytest

from qcar_id._progress import Steps, advance, step


def test_a_line_per_finished_step_off_a_terminal():
    buf = io.StringIO()
    with Steps("report", 3, stream=buf) as s:
        with step(s, "record"):
            pass
        advance(s, "fit", "3 starts")
        with pytest.raises(ValueError), step(s, "frf"):
            raise ValueError  # a failed step is not counted as done
    lines = buf.getvalue().splitlines()
    assert len(lines) == 2, lines
    assert re.fullmatch(r"report: record done \(1/3\), \d+\.\d s", lines[0]), lines[0]
    assert re.fullmatch(r"report: fit done \(2/3\), 3 starts, \d+\.\d s", lines[1]), lines[1]
    assert s.done == 2


def test_a_bar_on_a_terminal_that_is_cleared_at_the_end():
    buf = io.StringIO()
    with Steps("frf sweep", 2, stream=buf, tty=True) as s:
        s.advance("dwell_03Hz")
        s.advance("dwell_04Hz")
    out = buf.getvalue()
    assert "frf sweep" in out and "2/2" in out  # drawn with the count
    assert "\x1b[" in out  # terminal control: redrawn in place, then erased (transient)
    assert "dwell_04Hz done (2/2)," not in out  # no log lines on a terminal


def test_silent_without_progress():
    with step(None, "x"):
        pass
    advance(None, "x")  # nothing to tell, nothing raised
