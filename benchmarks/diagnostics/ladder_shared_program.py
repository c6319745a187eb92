"""The resolution ladder with one compiled lattice program against a program per rung.

    python benchmarks/diagnostics/ladder_shared_program.py

Runs `calibration.resolution.ladder` on the twelve reconstructions at 4, 3, 2 and 1 mm (its
rungs padded to one row count, so that they share one compiled program; the continuum column
beside them), then the same four lattice calibrations each with its own row count (a program
per rung, as before), in one process, and prints the wall and CPU times and the largest
relative difference of their R_d.
"""

import time

import numpy as np

from calibration import data, fit, resolution
from calibration.models import ColumnModel, column_depth
from jaxsph.columns import ColumnConfig


def main():
    ps = data.reconstructions()
    t, c = time.perf_counter(), time.process_time()
    res = resolution.ladder(ps, loss="bulk", dps=(0.004, 0.003, 0.002, 0.001))
    print(f"one program (and the continuum column): {time.perf_counter() - t:.1f} s wall,"
          f" {time.process_time() - c:.1f} CPU-s; rows {next(iter(res.configs.values())).rows}")
    t, c = time.perf_counter(), time.process_time()
    sep = []
    for dp in res.dps:
        m = ColumnModel(ColumnConfig(model="lattice", dp=float(dp), scheme="consistent",
                                     max_depth=column_depth(ps)))
        sep.append([r.rd for r in fit.sweep(m, ps, loss="bulk")])
    print(f"a program per rung: {time.perf_counter() - t:.1f} s wall,"
          f" {time.process_time() - c:.1f} CPU-s")
    diff = np.max(np.abs(res.lattice / np.array(sep).T - 1))
    print(f"largest relative R_d difference: {diff:.2g}")


if __name__ == "__main__":
    main()
