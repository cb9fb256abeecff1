#!/bin/bash
# The lab benchmark (8 stations x 200 trials) three ways, alternating, release build:
#  before: one owner login, plain TCP (sslmode=disable)
#  tls:    one owner login, TLS verify-full
#  after:  a station login each, TLS verify-full, row-level policies
cd "$(dirname "$0")/../.."
TLS_URL="$(bash packaging/test-postgres.sh url)"
PLAIN_URL="${TLS_URL%%\?*}?sslmode=disable"
# Needs the tests' server: bash packaging/test-postgres.sh start
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/var/tmp/rel-records}"
for round in 1 2 3; do
  for mode in before tls after; do
    case $mode in
      before) url=$PLAIN_URL; t=lab; f=eight_stations_at_once;;
      tls) url=$TLS_URL; t=lab; f=eight_stations_at_once;;
      after) url=$TLS_URL; t=roles; f=eight_station_logins;;
    esac
    line=$(LAPSIM_TEST_POSTGRES="$url" cargo test -q --release -p records --test $t $f -- --nocapture 2>&1 | grep -o 'commit_ms: Percentiles { p50: [0-9.]*, p99: [0-9.]* }.*seconds: [0-9.]*' | head -1)
    echo "$round $mode $line"
  done
done
