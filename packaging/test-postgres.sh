#!/usr/bin/env bash
# A PostgreSQL server of the tests' own: its own data directory and port, never the
# machine's cluster. `.ci/run` starts it before the tests and stops it after; the lab tests
# kill it (SIGKILL) and start it again through this script.
#
#   packaging/test-postgres.sh start   # initialises on first use, then starts; prints the URL
#   packaging/test-postgres.sh kill    # SIGKILL to the server, as a power cut would
#   packaging/test-postgres.sh stop
#   packaging/test-postgres.sh url
#
# The server speaks TLS with a certificate from a CA made here (`$DIR/tls/ca.crt`); the URL
# verifies it (sslmode=verify-full). Plain connections still work where a URL asks for them
# (sslmode=disable), as a lab's misconfigured station would.
#
# LAPSIM_TEST_PG_DIR (default /var/tmp/lapsim-test-pg) and LAPSIM_TEST_PG_PORT (55432) move it;
# LAPSIM_TEST_PG_TLS=off makes a server that has no TLS at all (a test that a station under
# verify-full refuses one runs such a second server).
set -euo pipefail

DIR="${LAPSIM_TEST_PG_DIR:-/var/tmp/lapsim-test-pg}"
PORT="${LAPSIM_TEST_PG_PORT:-55432}"
DATA="$DIR/data"
USER_NAME=lapsim
PASSWORD=lapsim-test
TLS="$DIR/tls"
# Over TLS, the server's certificate verified against the tests' own CA (its name is
# 127.0.0.1 only: `localhost` does not match it, which a test relies on).
URL="postgres://$USER_NAME:$PASSWORD@127.0.0.1:$PORT/postgres?sslmode=verify-full&sslrootcert=$TLS/ca.crt"
SSL_OPTIONS="-c ssl=on -c ssl_cert_file=$TLS/server.crt -c ssl_key_file=$TLS/server.key"
if [ "${LAPSIM_TEST_PG_TLS:-on}" = "off" ]; then
  URL="postgres://$USER_NAME:$PASSWORD@127.0.0.1:$PORT/postgres?sslmode=disable"
  SSL_OPTIONS="-c ssl=off"
fi

bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1 || true)
if [ -z "$bin" ] || [ ! -x "$bin/pg_ctl" ]; then
  echo "test-postgres: no PostgreSQL server installed (packaging/setup.sh installs it)" >&2
  exit 1
fi

# PostgreSQL refuses to run as root: as root, run it as the `postgres` user the package made.
as_server() {
  if [ "$(id -u)" -eq 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}

# A CA of the tests' own and a server certificate it signs, made once.
make_certificates() {
  [ -f "$TLS/server.crt" ] && [ -f "$TLS/ca.crt" ] && return
  rm -rf "$TLS"
  mkdir -p "$TLS"
  (
    cd "$TLS"
    openssl req -x509 -newkey rsa:2048 -nodes -days 3650 -subj "/CN=lapsim test CA" \
      -keyout ca.key -out ca.crt 2>/dev/null
    openssl req -newkey rsa:2048 -nodes -subj "/CN=127.0.0.1" \
      -keyout server.key -out server.csr 2>/dev/null
    printf 'subjectAltName=IP:127.0.0.1\n' > san.ext
    openssl x509 -req -in server.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 3650 \
      -extfile san.ext -out server.crt 2>/dev/null
    chmod 600 server.key ca.key
    chmod 644 ca.crt server.crt
  )
  if [ "$(id -u)" -eq 0 ]; then chown -R postgres: "$TLS"; fi
}

case "${1:-}" in
  start)
    mkdir -p "$DIR"
    if [ "$(id -u)" -eq 0 ]; then chown postgres: "$DIR"; fi
    make_certificates
    if [ ! -f "$DATA/PG_VERSION" ]; then
      pwfile=$(mktemp)
      echo "$PASSWORD" > "$pwfile"
      chmod 644 "$pwfile"
      as_server "$bin/initdb" -D "$DATA" -U "$USER_NAME" --pwfile="$pwfile" \
        --auth-host=scram-sha-256 --auth-local=scram-sha-256 -E UTF8 >"$DIR/initdb.log"
      rm -f "$pwfile"
    fi
    if as_server "$bin/pg_ctl" -D "$DATA" status >/dev/null 2>&1; then
      echo "$URL"
      exit 0
    fi
    # Only the loopback; the socket in the data directory, not the system's.
    as_server "$bin/pg_ctl" -D "$DATA" -w -t 60 -l "$DIR/server.log" \
      -o "-p $PORT -c listen_addresses=127.0.0.1 -k $DATA -c max_connections=200 -c fsync=on $SSL_OPTIONS" \
      start >/dev/null
    echo "$URL"
    ;;
  kill)
    if [ -f "$DATA/postmaster.pid" ]; then
      main=$(head -1 "$DATA/postmaster.pid")
      children=$(pgrep -P "$main" || true)
      kill -9 "$main" 2>/dev/null || true
      # Its children notice the postmaster is gone and leave (they hold the listening
      # socket until then); what is still there after 15 s goes the same way.
      for _ in $(seq 1 150); do
        alive=""
        for c in $children; do kill -0 "$c" 2>/dev/null && alive="$alive $c"; done
        [ -z "$alive" ] && break
        sleep 0.1
      done
      for c in $children; do kill -9 "$c" 2>/dev/null || true; done
    fi
    ;;
  stop)
    if [ -f "$DATA/postmaster.pid" ]; then
      as_server "$bin/pg_ctl" -D "$DATA" -m fast -w stop >/dev/null || true
    fi
    ;;
  url)
    echo "$URL"
    ;;
  *)
    echo "usage: $0 start|kill|stop|url" >&2
    exit 2
    ;;
esac
