"""Test-session setup: float64 everywhere, no persistent compilation cache, and the one small
channel the suite shares.

x64 is switched on at import time of this conftest, before any test module builds an array, so
that invariant tests can use round-off tolerances. Scenes built with `dtype=None` then get float64.
"""

import os

import jax

jax.config.update("jax_enable_x64", True)
# the command line's persistent compilation cache (jaxsph.cli.compilation_cache) stays off in the
# suite, which must not write to the user's home (its own test turns it on in a temporary folder)
os.environ["JAXSPH_COMPILATION_CACHE"] = "0"

import pytest  # noqa: E402

# The shared small channel of the test suite: 40 x 10 fluid particles on a square lattice of
# d_p = 4 mm over 3 bed rows, 520 particles. Reusing one size keeps the number of compiled shapes
# (and so the run time on a busy machine) small.
# (datum bed: the depth is the model's own, from the zero-velocity plane, so the shape is fixed)
SMALL_CHANNEL = dict(depth=0.04, slope=0.004, rd=0.012, dp=0.004, datum="bed")


@pytest.fixture(scope="session")
def small_channel():
    """The shared 520-particle channel, at rest (float64)."""
    import jaxsph

    return jaxsph.channel(**SMALL_CHANNEL)


@pytest.fixture(autouse=True)
def _release_compiled_programs_after_a_slow_test(request):
    """A slow test's compiled programs are its own: release them after it, so that one pytest
    process can run the whole slow suite (it ran out of this machine's 24 GB in its last tests,
    LLVM failing to allocate, with every earlier slow test's executables still held)."""
    yield
    if request.node.get_closest_marker("slow") is not None:
        import gc

        from calibration import sph

        sph._rollout_program.cache_clear()
        jax.clear_caches()
        gc.collect()


class Interrupted(Exception):
    """Raised by `interrupt_run_after` (a stand-in for the user's Ctrl-C)."""


@pytest.fixture
def interrupt_run_after(monkeypatch):
    """interrupt_run_after(n): the next `jaxsph.runner` run raises `Interrupted` after its n-th
    progress report (the one after a chunk's checkpoint when n >= 2); interrupt_run_after(None)
    lets runs go on again."""
    from jaxsph import runner

    original = runner.Progress.__call__

    def arm(n):
        if n is None:
            monkeypatch.setattr(runner.Progress, "__call__", original)
            return
        calls = {"n": 0}

        def interrupting(self, *a):
            original(self, *a)
            calls["n"] += 1
            if calls["n"] == n:
                raise Interrupted

        monkeypatch.setattr(runner.Progress, "__call__", interrupting)

    return arm
