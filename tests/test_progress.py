"""The progress display: a bar on a terminal, plain lines (no carriage returns) in files."""

import io

import numpy as np

from jaxsph.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _drive(progress):
    for k in range(1, 6):
        progress(np.array([0.2 * k, 0.2 * k + 0.1]), np.array([100 * k, 100 * k]), 0.5 * k,
                 np.array([0.31, 0.42]))
    progress.close()


def test_a_file_gets_plain_lines_without_carriage_returns():
    out = io.StringIO()
    _drive(Progress(1.0, stream=out, every=0.0, label="2 channels"))
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 5 and lines[-1].startswith("2 channels: t = 1.000 / 1 s (100 %)")
    assert "U = [0.3100, 0.4200] m/s" in lines[-1] and "400 steps/s" in lines[-1]


def test_a_file_gets_one_line_per_interval_and_the_last_state():
    out = io.StringIO()
    _drive(Progress(1.0, stream=out, every=3600.0))
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and "t = 0.200" in lines[0] and "t = 1.000" in lines[1]


def test_a_terminal_gets_a_bar_that_follows_the_slowest_member():
    out = _Terminal()
    _drive(Progress(1.0, stream=out, label="S004H40"))
    text = out.getvalue()
    assert "\r" in text and "S004H40: 100%" in text and "t = 1.000/1 s" in text


def test_quiet_prints_nothing():
    out = _Terminal()
    _drive(Progress(1.0, quiet=True, stream=out))
    assert out.getvalue() == ""
