#!/usr/bin/env bash
# The issue-27 ratio: a one-test 2D calibration against a fixed run timed beside it, at the
# settings before issue 27 (c_0 = 16 m/s, 30 s runs averaged over 5 s, no asymptote fit) and at
# the defaults, one after the other on an otherwise idle CPU (CPU = user + system seconds).
#   bash benchmarks/calibration_cost_one_test.sh [OUTDIR]   -> OUTDIR/one_test_cost.txt
set -euo pipefail
out=${1:-one_test_cost}
mkdir -p "$out"
report="$out/one_test_cost.txt"
: > "$report"
timed() {  # name, command...
  local name=$1; shift
  /usr/bin/time -f "%U %S %e" -o "$out/$name.time" "$@" > "$out/$name.log" 2>&1
  read -r user sys wall < "$out/$name.time"
  echo "$name cpu_s $(python -c "print(round($user + $sys, 1))") wall_s $wall" | tee -a "$report"
}
fixed=(jaxsph run S002H60 --dp 0.005 --time 2 --integrator leapfrog --cfl 1 --columns 10
       --sound-speed 16 --init column --no-figures --quiet)
timed fixed_1 "${fixed[@]}" --out "$out/fixed_1.h5"
timed calibrate_before jaxsph calibrate --model sph --tests S002H60 --dp 0.005 --time 30 \
  --window 5 --sound-speed 16 --no-asymptote --out "$out/before"
timed calibrate_now jaxsph calibrate --model sph --tests S002H60 --dp 0.005 --out "$out/now"
timed fixed_2 "${fixed[@]}" --out "$out/fixed_2.h5"
python - "$report" <<'PY'
import sys
rows = {l.split()[0]: float(l.split()[2]) for l in open(sys.argv[1])}
fixed = 0.5 * (rows["fixed_1"] + rows["fixed_2"])
before, now = rows["calibrate_before"] / fixed, rows["calibrate_now"] / fixed
line = (f"ratio to the fixed run ({fixed:.1f} CPU-s, mean of the two): before {before:.2f},"
        f" now {now:.2f}, now / before {now / before:.3f} (goal <= 0.25)")
print(line)
open(sys.argv[1], "a").write(line + "\n")
PY
