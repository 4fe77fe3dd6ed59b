"""The progress line of long commands: on a terminal's stderr only, never on stdout, never piped."""

from __future__ import annotations

import io
import os
import pty
import re
import subprocess
import sys
import time

import pytest

from cobt.cli import main
from cobt.cli import progress as progress_mod
from cobt.cli import sim as sim_cli
from cobt.cli.progress import Progress, wanted


class Terminal(io.StringIO):
    """A stream that says it is a terminal (and has no size, like a new pty)."""

    def isatty(self) -> bool:
        return True


def _frames(text: str) -> list[str]:
    """The states the line went through: what was written between carriage returns."""
    return [f.strip() for f in text.split("\r") if f.strip()]


def test_on_a_terminal_the_line_says_what_runs_how_far_elapsed_and_eta():
    err, out = Terminal(), io.StringIO()
    with Progress("eval", 10, unit="trials", stream=err, out=out) as line:
        line.advance("eval pick_place (1/2): running", 4)
        line.say("  pick_place   4/10 normal   seed 3      ok")
        line.advance("eval pick_place (1/2): running", 5)
    frames = _frames(err.getvalue())
    assert any(
        re.fullmatch(r"eval pick_place \(1/2\): running 5/10 trials .* elapsed, ETA \d\d:\d\d", f)
        for f in frames
    ), frames
    # the command's own line went to stdout alone; the terminal line is erased at the end
    assert out.getvalue() == "  pick_place   4/10 normal   seed 3      ok\n"
    assert err.getvalue().endswith("\r")
    assert not _frames(err.getvalue().rsplit("\r", 2)[-2])  # the last frame is blank


def test_a_line_on_a_terminal_is_cleared_before_a_line_of_output():
    err = Terminal()
    with Progress("bench tables", 4, stream=err, out=err) as line:
        line.advance("bench tables: pick_place paused seed 0", 1)
        line.say("pick_place     paused     seed   0  ok")
    text = err.getvalue()
    said = text.index("pick_place     paused")
    # the progress line was overwritten with blanks (and the cursor returned) before the output
    assert re.search(r"\r +\r$", text[:said]), repr(text[:said])


def test_piped_or_with_json_nothing_but_the_output_is_written():
    err, out = io.StringIO(), io.StringIO()
    assert not wanted(err) and wanted(Terminal()) and not wanted(Terminal(), json_output=True)
    with Progress("record pick_place", stream=err, out=out) as line:
        hook = line.hook("record pick_place")
        hook("recording", 1, 100)
        line.say("recorded")
    assert err.getvalue() == "" and out.getvalue() == "recorded\n"


def test_a_hook_with_an_offset_counts_a_part_of_the_whole_run():
    err = Terminal()
    with Progress("eval", 10, unit="trials", stream=err) as line:
        line.hook("eval insert (2/2)", offset=5)("running", 3, 5)
        assert line._bar.n == 8 and line._bar.total == 10
        line.hook("record insert")("recording", 3, 7)
        assert line._bar.n == 3 and line._bar.total == 7
    assert "eval insert (2/2): running 8/10 trials" in err.getvalue()


def test_the_clock_redraws_the_elapsed_time_during_a_long_step(monkeypatch):
    monkeypatch.setattr(progress_mod, "REDRAW_S", 0.05)
    err = Terminal()
    with Progress("record pick_place", 10, unit="samples", stream=err) as line:
        line.advance("record pick_place: recording", 1)
        time.sleep(0.3)
    assert len(_frames(err.getvalue())) >= 4


def test_bench_json_prints_one_document_and_no_progress(monkeypatch, capsys):
    monkeypatch.setattr(sys, "stderr", Terminal())  # a terminal, but --json asks for a document
    seen = {}

    def bench(**kw):
        seen.update(kw)
        kw["advance"]("recording pick_place", 0, 8)
        return {"learn_s": 0.1}

    monkeypatch.setattr(sim_cli.bench, "bench", bench)
    assert main(["bench", "--json"]) == 0
    assert capsys.readouterr().out == '{"learn_s": 0.1}\n'
    assert sys.stderr.getvalue() == ""
    assert "advance" in seen


# `cobt record` as a user runs it, under a pseudo-terminal; the simulation is replaced by a stand-in
# that reports as record() does (tests/test_recorder.py checks record()'s own reports), so the
# test takes the time of an interpreter start, not of a recording.
FAST_RECORD = """
import sys, time
import numpy as np
from cobt.cli import main, sim
from cobt.sim.recorder import Recording

def record(task, seed=0, novice=False, style="paused", advance=None):
    n = 2001
    for k in range(0, n - 1, 250):
        advance("recording", k + 1, n)
        time.sleep(0.05)
    t = np.arange(n) * 0.002
    pose = np.tile([0.4, 0.0, 0.2, 1.0, 0.0, 0.0, 0.0], (n, 1))
    return Recording(t, pose, np.zeros(n), {"cube": pose}, task, seed, {}, (), np.zeros((n, 6)), style)

sim.record = record
sys.exit(main(sys.argv[1:]))
"""


def _run(argv: list[str], terminal: bool) -> tuple[int, str, str]:
    """Run ``python -c FAST_RECORD argv`` with stderr a pseudo-terminal or a pipe: (exit status,
    stdout, stderr)."""
    command = [sys.executable, "-c", FAST_RECORD, *argv]
    if not terminal:
        done = subprocess.run(command, capture_output=True, text=True, timeout=120)
        return done.returncode, done.stdout, done.stderr
    master, slave = pty.openpty()
    try:
        proc = subprocess.Popen(
            command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave
        )
    finally:
        os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the process closed the terminal
            break
        if not chunk:
            break
        err += chunk
    os.close(master)
    out = proc.stdout.read().decode()
    return proc.wait(timeout=120), out, err.decode()


RECORDED = r"recorded pick_place \(seed 0\): 2001 samples, .* -> .*d\.csv  \(.* s\)\n"


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs a pseudo-terminal")
def test_cobt_record_on_a_terminal_shows_progress_on_stderr_and_keeps_stdout_clean(tmp_path):
    rc, out, err = _run(["record", "pick_place", "-o", str(tmp_path / "d.csv")], terminal=True)
    assert rc == 0, err
    assert re.fullmatch(RECORDED, out)
    frames = _frames(err)
    assert any(
        re.match(r"record pick_place: recording \d+/2001 samples .* elapsed, ETA", f)
        for f in frames
    ), frames[:5]
    assert "record pick_place: writing the CSV 2001/2001 samples" in err


def test_cobt_record_piped_prints_its_line_and_nothing_else(tmp_path):
    rc, out, err = _run(["record", "pick_place", "-o", str(tmp_path / "d.csv")], terminal=False)
    assert rc == 0 and err == ""
    assert re.fullmatch(RECORDED, out)
