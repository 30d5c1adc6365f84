# Sourced by scripts/test.sh: a throwaway PostgreSQL cluster for the tests of the shared-database
# backend. Installs Debian's postgresql if it is missing, creates a cluster in a temporary
# directory owned by a non-root user (initdb refuses root), starts it on a free loopback port
# with its socket in that directory, exports ROBOPT_TEST_POSTGRES (a superuser URL the tests
# create their databases with), and stops and removes the cluster when the shell exits.
# Set ROBOPT_TEST_POSTGRES yourself to use a server of your own instead.

start_test_postgres() {
  if [ -n "${ROBOPT_TEST_POSTGRES:-}" ]; then
    echo "== PostgreSQL: using ROBOPT_TEST_POSTGRES from the environment"
    return
  fi
  local sudo_cmd=""
  [ "$(id -u)" = 0 ] || sudo_cmd=sudo
  if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
    echo "== installing postgresql (the shared-database backend's tests)"
    $sudo_cmd apt-get install -y -qq --no-install-recommends postgresql >/dev/null \
      || { $sudo_cmd apt-get update -qq && $sudo_cmd apt-get install -y -qq --no-install-recommends postgresql >/dev/null; }
  fi
  local bin
  bin=$(dirname "$(ls -d /usr/lib/postgresql/*/bin/initdb | sort -V | tail -n 1)")
  # The cluster's owner: this user, or Debian's `postgres` account when running as root.
  local as_owner=()
  if [ "$(id -u)" = 0 ]; then
    as_owner=(runuser -u postgres --)
  fi
  PG_TEST_DIR=$(mktemp -d /tmp/robopt-pg.XXXXXX)
  chmod 755 "$PG_TEST_DIR"
  [ "$(id -u)" = 0 ] && chown postgres "$PG_TEST_DIR"
  local port
  port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
  echo "== PostgreSQL: a test cluster in $PG_TEST_DIR on 127.0.0.1:$port"
  "${as_owner[@]}" "$bin/initdb" -D "$PG_TEST_DIR/data" -U postgres --auth=trust -E UTF8 >"$PG_TEST_DIR/initdb.log" 2>&1 \
    || { cat "$PG_TEST_DIR/initdb.log"; return 1; }
  # Enough connections for every test's servers at once (each server pools up to 16).
  "${as_owner[@]}" "$bin/pg_ctl" -D "$PG_TEST_DIR/data" -l "$PG_TEST_DIR/server.log" -w \
    -o "-c listen_addresses=127.0.0.1 -c port=$port -c unix_socket_directories=$PG_TEST_DIR -c max_connections=500 -c fsync=on" \
    start >/dev/null || { cat "$PG_TEST_DIR/server.log"; return 1; }
  PG_TEST_BIN=$bin
  PG_TEST_OWNER=("${as_owner[@]}")
  trap stop_test_postgres EXIT
  export ROBOPT_TEST_POSTGRES="postgres://postgres@127.0.0.1:$port/postgres"
}

stop_test_postgres() {
  if [ -n "${PG_TEST_DIR:-}" ] && [ -d "$PG_TEST_DIR/data" ]; then
    "${PG_TEST_OWNER[@]}" "$PG_TEST_BIN/pg_ctl" -D "$PG_TEST_DIR/data" -m immediate stop >/dev/null 2>&1 || true
    rm -rf "$PG_TEST_DIR"
  fi
}
