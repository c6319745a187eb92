"""Progress of a run: simulated time, steps per second and the depth-mean velocity.

Where it goes decides how it is drawn:
- a terminal: a tqdm bar on stderr, redrawn in place;
- a notebook: tqdm's widget when ipywidgets is installed, else the same text bar (notebooks
  honour the carriage return);
- a file or a pipe (a log, CI, `nohup`): one plain line every `every` wall seconds and at the end,
  never a carriage return, so that a log reads line by line.
tqdm is a dependency; where it is missing (an offline machine installed with --no-deps) the plain
lines are used everywhere.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def _in_notebook() -> bool:
    shell = sys.modules.get("IPython")
    if shell is None:
        return False
    ip = shell.get_ipython() if hasattr(shell, "get_ipython") else None
    return ip is not None and type(ip).__name__ == "ZMQInteractiveShell"


def _bar_class(stream):
    """The tqdm class for `stream`, or None where plain lines are wanted."""
    try:
        import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None
    if _in_notebook():
        try:
            import ipywidgets  # noqa: F401
            from tqdm.notebook import tqdm as bar
            return bar
        except ImportError:
            return tqdm.tqdm
    isatty = getattr(stream, "isatty", None)
    return tqdm.tqdm if isatty is not None and isatty() else None


class Progress:
    """Call with (t, steps, wall, ubar) after each chunk; `close()` at the end.

    t and steps may be arrays (a batch): the bar follows the slowest member, the rate sums them.
    """

    def __init__(self, t_end: float, quiet: bool = False, *, stream=None, every: float = 30.0,
                 label: str = "run"):
        self.t_end, self.quiet, self.every, self.label = float(t_end), quiet, every, label
        self.stream = sys.stderr if stream is None else stream
        self._bar, self._last, self._line = None, -np.inf, None
        if not quiet:
            cls = _bar_class(self.stream)
            if cls is not None:
                self._bar = cls(total=self.t_end, unit="s", file=self.stream, leave=True,
                                desc=label, bar_format="{desc}: {percentage:3.0f}%|{bar}| t ="
                                " {n:.3f}/{total:g} s [{elapsed}<{remaining}{postfix}]")

    def __call__(self, t, steps, wall, ubar):
        if self.quiet:
            return
        t_min = float(np.min(t))
        rate = float(np.sum(steps)) / max(wall, 1e-9)
        u = np.atleast_1d(np.asarray(ubar, float))
        shown = ", ".join(f"{x:.4f}" for x in u[:4]) + (", ..." if u.size > 4 else "")
        if self._bar is not None:
            self._bar.n = min(t_min, self.t_end)
            self._bar.set_postfix_str(f"{rate:.0f} steps/s, U = [{shown}] m/s", refresh=False)
            self._bar.refresh()
            return
        pct = 100 * t_min / self.t_end
        self._line = (f"{self.label}: t = {t_min:.3f} / {self.t_end:g} s ({pct:3.0f} %),"
                      f" {rate:.0f} steps/s, wall {wall:.0f} s, U = [{shown}] m/s")
        now = time.perf_counter()
        if now - self._last >= self.every:
            print(self._line, file=self.stream, flush=True)
            self._last, self._line = now, None

    def close(self):
        if self._bar is not None:
            self._bar.close()
        elif self._line is not None and not self.quiet:  # the last state, if not yet printed
            print(self._line, file=self.stream, flush=True)
