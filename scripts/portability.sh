#!/usr/bin/env bash
# The numerical tests as another machine would run them: numba compiling for
# another CPU, numba off, and NumPy's maths library rounding otherwise (see
# scripts/ulp_noise.py). Not part of `make test` (it runs these files four
# times, about 5 minutes on 2 cores); `make portability` runs it in the install tree.
# Exit status: 0 if every run passed, 1 otherwise.
set -uo pipefail
cd "$(dirname "$0")/.."
files=(test/test_batch.py test/test_dynamics.py test/test_model.py test/test_rig_layout.py
       test/test_mujoco_rig.py test/test_design_map.py test/test_figures.py
       test/test_penalty_limit.py test/test_basin.py test/test_basin_map.py
       test/test_stability.py test/test_stability_map.py)
failed=0
log=$(mktemp)
trap 'rm -f "$log"' EXIT
run() {
    local label=$1
    shift
    echo "== $label"
    "$@" pytest -q -p no:cacheprovider "${files[@]}" >"$log" 2>&1
    local status=$?
    tail -n 1 "$log"
    [ "$status" = 0 ] || failed=1
}
echo "portability of the numerical tests at $(git rev-parse --short HEAD 2>/dev/null || echo '?')"
run 'as built' env
run 'NUMBA_CPU_NAME=generic' env NUMBA_CPU_NAME=generic
run 'NUMBA_DISABLE_JIT=1' env NUMBA_DISABLE_JIT=1
run 'NumPy sin, cos, exp off by up to 4 ULP' env PYTHONPATH="scripts:${PYTHONPATH:-}" \
    PYTEST_ADDOPTS='-p ulp_noise'
exit $failed
