#!/usr/bin/env bash
# The report on an unexplained joint: twin data whose yaw has a friction that varies with the
# angle (truth.toml: a custom term the catalogue lacks, on top of dry friction), recorded
# through the simulated rig on a pseudo-terminal, then the engineer's steps: the catalogue's
# best additions, and the report on the model they leave. Run from the repository root after
# `cargo build --release -p rig-cli`; writes report/ here.
set -euo pipefail
R=${R:-target/release/rig}; D=docs/results/report-unexplained; T=$(mktemp -d)
$R calibrate excitation --out "$T/exc.csv" --seconds 30
$R sim-device --model $D/truth.toml > "$T/dev.txt" 2>&1 &
DEV=$!; trap 'kill $DEV 2>/dev/null || true' EXIT
sleep 2
$R record --port "$(head -1 "$T/dev.txt")" --commands "$T/exc.csv" --out $D/fault.csv
$R calibrate fit --data $D/fault.csv --add coulomb:yaw --out "$T/step1.toml" > /dev/null
$R calibrate fit --data $D/fault.csv --model "$T/step1.toml" --add stribeck:yaw --out $D/model.toml > /dev/null
$R calibrate diagnose --data $D/fault.csv --model $D/model.toml > $D/diagnose.txt
$R calibrate report --data $D/fault.csv --model $D/model.toml --out $D/report
