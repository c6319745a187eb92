"""The measured gradient horizon of the particle solver governs the calibration's gradient method.

No particle run here: the rule depends only on the differentiated rollout's length, and the
fallback is exercised on a stand-in 2D model whose evaluations are numpy.
"""

import csv
from pathlib import Path

import numpy as np
import pytest

from calibration import data, fit, losses, sph
from calibration.models import Evaluation
from calibration.sph import RELIABLE_ROLLOUT_STEPS, SphModel

PROFILE = data.reconstruction("S004H40")


def _long(model_cls=SphModel):
    """A model whose differentiated steps are more than the horizon (the averaging window
    sets the number of 30-step chunks)."""
    model = model_cls(average=0.01)
    while model.differentiated_steps <= RELIABLE_ROLLOUT_STEPS:
        model = model_cls(average=1.25 * model.average)
    return model


def test_horizon_constant_is_the_benchmark_measurement():
    csv_path = "benchmarks/results/gradient_horizon.csv"
    assert csv_path in sph.HORIZON_SOURCE
    with open(Path(__file__).parents[1] / csv_path) as f:
        rows = list(csv.DictReader(f))
    good = [int(r["steps"]) for r in rows
            if float(r["rel_error"]) <= 0.1 and float(r["fd_spread"]) <= 0.1]
    bad = [int(r["steps"]) for r in rows if int(r["steps"]) not in good]
    # the constant is the longest measured length below the first failing one
    assert RELIABLE_ROLLOUT_STEPS == max(s for s in good if not bad or s < min(bad))


def test_rollouts_within_the_horizon_pass_and_longer_ones_are_refused_with_the_reason():
    short = SphModel(dp=0.004, spinup=0.01, average=0.01)  # the calibration tests' 2D setting
    assert short.differentiated_steps <= RELIABLE_ROLLOUT_STEPS
    assert short.gradient_precheck([PROFILE, PROFILE]) == [None, None]
    # the gradient is carried back through the spin-up too: a long one is refused as well
    spun = SphModel(dp=0.004, spinup=3.0, average=0.01)
    assert spun.rollout_steps == short.rollout_steps
    assert spun.differentiated_steps > RELIABLE_ROLLOUT_STEPS and all(
        spun.gradient_precheck([PROFILE]))
    reasons = _long().gradient_precheck([PROFILE, PROFILE])
    assert len(reasons) == 2 and all(reasons)
    assert f"{RELIABLE_ROLLOUT_STEPS} steps" in reasons[0]
    assert "benchmarks/gradient_horizon.py" in reasons[0]


def test_a_finished_descent_path_beyond_the_horizon_is_flagged_too():
    # a path whose every other check would pass: finite, column-sign agreement, decreasing loss
    path = {"rd": np.array([[0.02], [0.015]]), "objective": np.array([[0.05], [0.01]]),
            "grad": np.array([[1.0], [0.5]]), "grad_column": np.array([[2.0], [1.0]])}
    ok = SphModel(dp=0.004, spinup=0.01, average=0.01).gradient_reliability(dict(path))
    assert ok == [None]
    flagged = _long().gradient_reliability(dict(path))
    assert "longer than the" in flagged[0]


class _FakeSph(SphModel):
    """The 2D model's horizon rule with numpy evaluations (loss |R_d - 8 mm|); records calls."""

    calls = []  # (n, gradient) per evaluation, shared by all instances

    def evaluate(self, rd, targets, weights, gradient=False):
        rd = np.asarray(rd, float)
        type(self).calls.append((len(rd), gradient))
        err = np.abs(rd - 0.008)
        metrics = {k: err for k in losses.METRICS}
        metrics.update(U_model=np.ones_like(rd), U_data=np.ones_like(rd),
                       grad_column=np.sign(rd - 0.008))
        return Evaluation(objective=err, grad=np.sign(rd - 0.008), metrics=metrics,
                          u_model=np.zeros((len(rd), targets.z.shape[1])),
                          ok=np.ones(len(rd), bool))


def test_descent_beyond_the_horizon_runs_no_rollout_gradient_and_falls_back_to_the_sweep():
    _FakeSph.calls.clear()
    r = fit.descend(_long(_FakeSph), [PROFILE], rd0=0.02, steps=5)[0]
    assert not any(grad for _, grad in _FakeSph.calls)  # no gradient was asked for
    assert r.method == "sweep" and "fell back to the sweep" in r.note
    assert "no descent run" in r.note and "gradient_horizon" in r.note
    assert r.rd == pytest.approx(0.008, abs=2e-4)  # the sweep's answer, as in test_calibration
    # within the horizon the same stand-in descends on its gradient
    _FakeSph.calls.clear()
    d = fit.descend(_FakeSph(dp=0.004, spinup=0.01, average=0.01), [PROFILE], rd0=0.02,
                    steps=5)[0]
    assert d.method == "gradient" and any(grad for _, grad in _FakeSph.calls)
