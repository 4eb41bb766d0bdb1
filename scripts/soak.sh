#!/usr/bin/env bash
# Soak: run the demo and the DDS tests many times, first on their own and then
# with one CPU hog running beside them, and report how often each run passed and
# how long it took.
#
# Usage: `make soak` (it builds first and runs this inside the install tree), or
# by hand from the repo root after `source .venv/bin/activate &&
# source install/setup.bash`:
#     bash scripts/soak.sh
#     SOAK_DEMO_RUNS=50 SOAK_TEST_RUNS=0 make soak
#     SOAK_VIEW=1 SOAK_TEST_RUNS=0 make soak
#     SOAK_DEMO_RUNS=0 SOAK_TESTS='test/test_closed_loop.py -k stable' make soak
#
# Environment (all optional):
#     SOAK_DEMO_RUNS     demo runs in each demo set (default 20)
#     SOAK_TEST_RUNS     test runs in each tests set (default 5)
#     SOAK_TESTS         pytest arguments, split on spaces (default: test)
#     SOAK_VIEW          1: every demo run has the live view on (`scripts/demo.sh
#                        --view`, as `make demo VIEW=1`: rig_view and its Foxglove
#                        server on 127.0.0.1:8765 beside the nodes), and a run
#                        whose rig_view ends with an error fails; 0 (default):
#                        without it
#     SOAK_DEMO_TIMEOUT  seconds before a demo run is killed (default 600)
#     SOAK_TEST_TIMEOUT  seconds before a test run is killed (default 1800)
#     SOAK_DIR           output directory, must be new or empty
#                        (default log/soak-<date>-<time>)
#     ROS_DOMAIN_ID      if set, every run uses it; otherwise each run claims
#                        a domain in 1..100 that no other run on the machine
#                        holds (musculo_ros/tools/domains.py)
#
# Four sets, in this order: demo, demo+hog, tests, tests+hog. A "+hog" set runs
# beside one `python3 -c 'while True: pass'`, started before the set and killed
# after it. Commands: `bash scripts/demo.sh` (with SOAK_VIEW=1
# `bash scripts/demo.sh --view`) and `pytest -q -p no:cacheprovider $SOAK_TESTS`.
#
# Every run has a fresh directory, SOAK_DIR/<set>/<NN>/, which is also its
# MUSCULO_ROS_LOG_DIR and TMPDIR (so the nodes' *.log files land there); its
# stdout and stderr go to output.txt there. Each run gets
# ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and, with a fixed ROS_DOMAIN_ID, that
# domain (for tests also as MUSCULO_ROS_TEST_DOMAIN). Each run is in a session of its own under `timeout`;
# whatever is left of that session when the run ends (or times out) is killed.
#
# Output: one line per run as it finishes, with the tail of output.txt and of
# every *.log for a failed run; a summary table at the end. A run that leaves
# processes behind says so, and lists them in its leftover.txt. Files in SOAK_DIR:
# runs.tsv (one line per run) and summary.json (per set: passed, total,
# wall_min, wall_median, wall_max, left_processes; "view": whether the demo
# runs had the view on; plus "machine": nproc, cpu_model, python, date, and the
# source: commit, uncommitted_changes).
# `python scripts/gen_docs.py --soak SOAK_DIR/summary.json` copies it to
# docs/soak/summary.json and renders docs/dependability.md from it.
#
# Exit status: 0 if every run passed, 1 if any failed, 2 for bad settings,
# 130/143 if interrupted (the summary of the runs so far is still written).
set -uo pipefail

# Seconds between the TERM that `timeout` sends and its KILL.
readonly KILL_GRACE=10

die() {
    echo "soak: $*" >&2
    exit 2
}

is_count() {
    [[ $1 =~ ^[0-9]+$ ]]
}

# --- settings --------------------------------------------------------------

demo_runs=${SOAK_DEMO_RUNS:-20}
test_runs=${SOAK_TEST_RUNS:-5}
demo_timeout=${SOAK_DEMO_TIMEOUT:-600}
test_timeout=${SOAK_TEST_TIMEOUT:-1800}
read -ra test_args <<<"${SOAK_TESTS:-test}"
view=${SOAK_VIEW:-0}
fixed_domain=${ROS_DOMAIN_ID:-}
started=$(date --iso-8601=seconds)

for name in demo_runs test_runs demo_timeout test_timeout; do
    is_count "${!name}" || die "$name must be a whole number, not '${!name}'"
done
(( demo_timeout > 0 && test_timeout > 0 )) || die 'timeouts must be positive'
[[ $view == 0 || $view == 1 ]] || die "SOAK_VIEW must be 0 or 1, not '$view'"
[[ -z $fixed_domain ]] || is_count "$fixed_domain" || die "ROS_DOMAIN_ID '$fixed_domain' is not a number"
[[ -n ${AMENT_PREFIX_PATH:-} ]] || die 'run inside the install tree: make soak, or source install/setup.bash first'
(( ${#test_args[@]} > 0 )) || test_args=(test)

soak_dir=${SOAK_DIR:-log/soak-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$soak_dir" || die "cannot create $soak_dir"
[[ -z $(ls -A "$soak_dir") ]] || die "$soak_dir is not empty: choose another SOAK_DIR"
soak_dir=$(cd "$soak_dir" && pwd)
runs_tsv=$soak_dir/runs.tsv
printf 'set\tindex\tstatus\texit\twall_s\tdomain\tleftover\tdir\n' >"$runs_tsv"

# --- processes: the hog, the current run, and cleaning up after both -------

hog_pid=
run_sid=
interrupted=0

start_hog() {
    python3 -c 'while True: pass' </dev/null &
    hog_pid=$!
}

stop_hog() {
    [[ -n $hog_pid ]] || return 0
    kill "$hog_pid" 2>/dev/null
    wait "$hog_pid" 2>/dev/null
    hog_pid=
}

# sweep_session SID [FILE]: KILL every process still in session SID, until
# none is left (one may fork while we look); list them in FILE; print how many.
sweep_session() {
    local sid=$1 file=${2:-/dev/null} round pid state args
    local -A seen=()
    local -a pids
    for (( round = 0; round < 100; round++ )); do
        pids=()
        while read -r pid state args; do
            [[ $state == Z* ]] && continue  # already dead, waiting to be reaped
            pids+=("$pid")
            [[ -n ${seen[$pid]:-} ]] || echo "$pid $args" >>"$file"
            seen[$pid]=1
        done < <(ps -o pid=,stat=,args= -s "$sid")
        (( ${#pids[@]} > 0 )) || break
        kill -KILL "${pids[@]}" 2>/dev/null
    done
    echo "${#seen[@]}"
}

# Ctrl-C or TERM: stop the current run (timeout passes the TERM on, and KILLs
# after KILL_GRACE); the loops see `interrupted` and stop starting runs.
# shellcheck disable=SC2329  # invoked by the traps below
on_signal() {
    interrupted=$1
    [[ -z $run_sid ]] || pkill -TERM -s "$run_sid"
}

# shellcheck disable=SC2329  # invoked by the trap below
cleanup() {
    stop_hog
    [[ -z $run_sid ]] || sweep_session "$run_sid" >/dev/null
}

trap 'on_signal 130' INT
trap 'on_signal 143' TERM
trap cleanup EXIT

# --- one run, one set ------------------------------------------------------

# Print the tails of a failed run's output.txt and of every *.log in its dir.
report_failure() {
    local dir=$1 log
    echo "  ---- last 30 lines of ${dir#"$soak_dir"/}/output.txt"
    tail -n 30 "$dir/output.txt" | sed 's/^/  | /'
    while IFS= read -r -d '' log; do
        echo "  ---- last 20 lines of ${log#"$soak_dir"/}"
        tail -n 20 "$log" | sed 's/^/  | /'
    done < <(find "$dir" -type f -name '*.log' -print0 | sort -z)
    echo '  ----'
}

# run_one SET INDEX COUNT TIMEOUT COMMAND...: one run in a fresh directory.
run_one() {
    local set=$1 index=$2 count=$3 limit=$4
    shift 4
    local dir domain start end wall rc status note='' leftover
    dir=$soak_dir/$set/$(printf '%02d' "$index")
    mkdir -p "$dir"
    domain=${fixed_domain:-claimed}
    local -a run_env=(
        MUSCULO_ROS_LOG_DIR="$dir" TMPDIR="$dir" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
    )
    if [[ -n $fixed_domain ]]; then
        run_env+=(ROS_DOMAIN_ID="$domain")
        [[ $set != tests* ]] || run_env+=(MUSCULO_ROS_TEST_DOMAIN="$domain")
    fi

    start=$(date +%s.%N)
    # A background child of a non-interactive shell is no group leader, so
    # setsid does not fork: $! is the new session's id, and `timeout` leads
    # its process group. Such a child starts with SIGINT and SIGQUIT ignored:
    # give them back, as the harness stops its nodes with SIGINT.
    env --default-signal=INT,QUIT "${run_env[@]}" setsid --wait \
        timeout --kill-after="$KILL_GRACE" "$limit" "$@" \
        </dev/null >"$dir/output.txt" 2>&1 &
    run_sid=$!
    while true; do
        wait "$run_sid"
        rc=$?
        # A trapped signal makes `wait` return early (status > 128): wait again.
        if (( rc <= 128 )) || ! kill -0 "$run_sid" 2>/dev/null; then
            break
        fi
    done
    end=$(date +%s.%N)
    leftover=$(sweep_session "$run_sid" "$dir/leftover.txt")
    run_sid=

    wall=$(LC_ALL=C awk -v a="$start" -v b="$end" 'BEGIN { printf "%.3f", b - a }')
    if (( rc == 0 )); then status=pass; else status=FAIL; fi
    if (( rc == 124 || (rc == 137 && ${wall%.*} >= limit) )); then
        note=" (timed out after ${limit} s)"
    fi
    (( !interrupted )) || note+=' (interrupted)'
    (( leftover == 0 )) || note+=" (killed $leftover leftover processes: leftover.txt)"
    # The demo goes on when a view fails (it only says so): the soak does not.
    if [[ $set == demo* ]] && (( view )) && grep -q 'rig_view ended with status' "$dir/output.txt"; then
        status=FAIL
        note+=' (rig_view ended with an error)'
    fi
    printf '%-10s %3d/%-3d %-4s exit=%-3d %9ss  domain=%s%s\n' \
        "$set" "$index" "$count" "$status" "$rc" "$wall" "$domain" "$note"
    printf '%s\t%d\t%s\t%d\t%s\t%s\t%d\t%s\n' \
        "$set" "$index" "$status" "$rc" "$wall" "$domain" "$leftover" "$dir" >>"$runs_tsv"
    [[ $status == pass ]] || report_failure "$dir"
}

# run_set SET COUNT TIMEOUT HOG COMMAND...: COUNT runs, beside the hog if HOG=1.
run_set() {
    local set=$1 count=$2 limit=$3 hog=$4 index
    shift 4
    (( count > 0 && !interrupted )) || return 0
    echo "== $set: $count runs of '$*', timeout $limit s"
    (( !hog )) || start_hog
    for (( index = 1; index <= count && !interrupted; index++ )); do
        run_one "$set" "$index" "$count" "$limit" "$@"
    done
    stop_hog
}

# --- the soak --------------------------------------------------------------

echo "soak: into $soak_dir, on $(nproc) CPUs, load $(cut -d' ' -f1-3 /proc/loadavg)"
demo_cmd=(bash scripts/demo.sh)
(( !view )) || demo_cmd+=(--view)
test_cmd=(pytest -q -p no:cacheprovider "${test_args[@]}")
run_set demo      "$demo_runs" "$demo_timeout" 0 "${demo_cmd[@]}"
run_set demo+hog  "$demo_runs" "$demo_timeout" 1 "${demo_cmd[@]}"
run_set tests     "$test_runs" "$test_timeout" 0 "${test_cmd[@]}"
run_set tests+hog "$test_runs" "$test_timeout" 1 "${test_cmd[@]}"
(( !interrupted )) || echo "soak: interrupted; summary of the runs so far"

# --- summary ---------------------------------------------------------------

SOAK_COMMIT=$(git rev-parse HEAD 2>/dev/null) \
SOAK_CHANGES=$(git status --porcelain --untracked-files=no 2>/dev/null | wc -l) \
SOAK_NPROC=$(nproc) SOAK_STARTED=$started SOAK_VIEW=$view \
python3 - "$runs_tsv" "$soak_dir/summary.json" <<'EOF'
import csv
import json
import os
import platform
import statistics
import sys

runs_tsv, summary_json = sys.argv[1:]
with open(runs_tsv, newline='') as f:
    runs = list(csv.DictReader(f, delimiter='\t'))

summary = {}
for name in ('demo', 'demo+hog', 'tests', 'tests+hog'):
    walls = [float(r['wall_s']) for r in runs if r['set'] == name]
    summary[name] = {
        'passed': sum(1 for r in runs if r['set'] == name and r['status'] == 'pass'),
        'total': len(walls),
        'wall_min': round(min(walls), 3) if walls else None,
        'wall_median': round(statistics.median(walls), 3) if walls else None,
        'wall_max': round(max(walls), 3) if walls else None,
        'left_processes': sum(1 for r in runs if r['set'] == name and r['leftover'] != '0'),
    }

summary['view'] = os.environ['SOAK_VIEW'] == '1'
cpu_model = 'unknown'
with open('/proc/cpuinfo') as f:
    for line in f:
        if line.startswith('model name'):
            cpu_model = line.split(':', 1)[1].strip()
            break
summary['machine'] = {
    'nproc': int(os.environ['SOAK_NPROC']),
    'cpu_model': cpu_model,
    'python': platform.python_version(),
    'date': os.environ['SOAK_STARTED'],
    'commit': os.environ['SOAK_COMMIT'] or None,
    'uncommitted_changes': int(os.environ['SOAK_CHANGES']) > 0,
}
with open(summary_json, 'w') as f:
    json.dump(summary, f, indent=2)
    f.write('\n')


def seconds(value):
    return '-' if value is None else f'{value:.1f}'


print()
print(f'{"set":<10} {"passed":>9} {"min s":>8} {"median s":>9} {"max s":>8}')
for name, s in summary.items():
    if name in ('machine', 'view'):
        continue
    print(f'{name:<10} {s["passed"]:>4}/{s["total"]:<4} {seconds(s["wall_min"]):>8}'
          f' {seconds(s["wall_median"]):>9} {seconds(s["wall_max"]):>8}')
m = summary['machine']
print(f'machine: {m["nproc"]} CPUs, {m["cpu_model"]}, Python {m["python"]}, {m["date"]}')
print(f'demo runs: {"with" if summary["view"] else "without"} the live view')
print(f'summary: {summary_json}')
EOF

failed=$(awk -F'\t' 'NR > 1 && $3 != "pass"' "$runs_tsv" | wc -l)
if (( interrupted )); then
    exit "$interrupted"
elif (( failed > 0 )); then
    echo "soak: $failed run(s) FAILED"
    exit 1
fi
echo 'soak: every run passed'
exit 0
