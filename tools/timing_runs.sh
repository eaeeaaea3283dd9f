#!/bin/bash
# Every timing-sensitive test, N runs in a row (default 5), beside one busy process, in a fresh
# clone of this repository's HEAD (its own venv, as CI builds it). Prints one line per run.
#   tools/timing_runs.sh [runs] [workdir]
set -u
RUNS=${1:-5}
WORK=${2:-/tmp/orca_timing_runs}
SRC=$(git -C "$(dirname "$0")/.." rev-parse --show-toplevel)
rm -rf "$WORK" && git clone -q "$SRC" "$WORK" && cd "$WORK" || exit 1
make .venv/.installed > build.log 2>&1 || { echo "build failed: $WORK/build.log"; exit 1; }
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_LOG_DIR="$WORK/out/ros_log"
export AMENT_PREFIX_PATH="$WORK/.venv"
TESTS="test/test_rig.py test/test_bridge_ros.py test/test_estimator_node.py
       test/test_record_replay_ros.py test/test_fleet_two_hosts.py test/test_mpc_node.py
       test/test_runner.py"
python3 -c 'while True: pass' & HOG=$!
trap 'kill $HOG' EXIT
echo "$(git log --oneline -1), $RUNS runs beside one busy process"
for i in $(seq 1 "$RUNS"); do
  start=$(date +%s)
  .venv/bin/python -m pytest -q -p no:cacheprovider $TESTS > "run$i.log" 2>&1
  echo "run $i: rc $?, $(( $(date +%s) - start )) s, $(tail -1 "run$i.log")"
done
