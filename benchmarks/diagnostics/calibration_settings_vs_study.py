"""The 2D calibration's run settings against the settings before them (30 s at c_0 = 16 m/s),
on the calibration's own runs, beside the speed-accuracy study's former 2D runner at those
settings (the record `benchmarks/results/calibration_settings/`).

    python benchmarks/diagnostics/calibration_settings_vs_study.py STUDY_CSV

STUDY_CSV: a speed_accuracy.csv holding, for the twelve tests at 4 mm in 10 columns, the study's
2D rows at the settings before and at the calibration's, as the study's own 2D runner wrote
them at commit 20bd5c6 (`git show 20bd5c6:benchmarks/speed_accuracy.py`; its options
`--levels 2d-periodic --dps 0.004 --time 30 --window 5 --columns 10 --integrator leapfrog
--cfl 1`, scheme "leapfrog C=1", and `... --time 8 --window 4 --columns 10
--calibration-runs`). That runner is gone: today's benchmarks/speed_accuracy.py runs its 2D
level through the calibration's ensemble, so the difference this script showed (up to 0.89 % in
U, S004H40) no longer arises. The script runs the calibration's own ensemble
(`calibration.ensemble.run_ensemble`, one member) at the settings before: 30 s at c_0 = 16 m/s
with full gravity, averaged over the last 5 s, no asymptote fit; and prints each test's U (over
H above the datum, at the shipped crest R_d) for the three.
"""

import csv
import dataclasses
import sys

from calibration.ensemble import DEFAULT_SETTINGS, run_ensemble
from jaxsph.cases import calibrated_rd, flume_cases
from jaxsph.runner import ChannelSpec


def main(study_csv: str) -> None:
    tests = [c.test_id for c in flume_cases()]
    specs = [ChannelSpec.from_case(t, rd=calibrated_rd(t)) for t in tests]
    before = dataclasses.replace(DEFAULT_SETTINGS, members=1, duration=30.0, window=5.0,
                                 sound_speed=16.0, compression_sound_speed=None,
                                 asymptote=False, columns=10)
    res = run_ensemble(specs, before, log=print)
    rows = {}
    with open(study_csv) as f:
        for r in csv.DictReader(f):
            if r["level"] == "2d-periodic" and float(r["dp"]) == 0.004:
                rows.setdefault(r["test_id"], {})[r["scheme"]] = float(r["U_model"])
    print("U [m/s] over H above the crests; differences from the calibration's runs at the"
          " settings before")
    for i, t in enumerate(tests):
        b = float(res.bulk[i, 0])
        old = rows[t]["leapfrog C=1"]
        new = rows[t]["calibration runs (c0 rule, asymptote)"]
        print(f"{t:9s} ensemble 30 s c0=16: {b:.5f}  study 30 s c0=16: {old:.5f}"
              f" ({100 * (old / b - 1):+.2f} %)  calibration runs 8 s: {new:.5f}"
              f" ({100 * (new / b - 1):+.2f} %)")


if __name__ == "__main__":
    main(sys.argv[1])
