#!/usr/bin/env bash
# Records one scan with a `shaker` binary and prints the file size per hour of scan.
# Usage: recording_size.sh SHAKER_BIN WORK_DIR LAYER(synthetic|beads) SCAN.toml
set -euo pipefail
BIN=$1; D=$2; LAYER=$3; SCAN=$4
HERE=$(cd "$(dirname "$0")" && pwd)
rm -rf "$D"; mkdir -p "$D"
cat > "$D/shaker.toml" <<EOC
data_dir = "data"
[backend]
kind = "sim"
layer = "$LAYER"
scene = "$HERE/../fixtures/tiny.toml"
EOC
"$BIN" daemon --config "$D/shaker.toml" 2> "$D/daemon.log" &
PID=$!
for _ in $(seq 200); do [ -S "$D/data/shaker.sock" ] && break; sleep 0.1; done
"$BIN" submit "$SCAN" --socket "$D/data/shaker.sock" --start
"$BIN" watch --until-run-end --timeout-s 3000 --socket "$D/data/shaker.sock" > "$D/watch.log"
kill -TERM $PID; wait $PID
python3 "$HERE/recording_size.py" "$(ls "$D"/data/runs/*.mcap | head -1)"
