# Sourced by scripts/test.sh: a throwaway PostgreSQL cluster for the tests of the shared-database
# backend. Installs Debian's postgresql if it is missing, creates a cluster in a temporary
# directory owned by a non-root user (initdb refuses root), starts it on a free loopback port
# with its socket in that directory, exports ROBOPT_TEST_POSTGRES (a superuser URL the tests
# create their databases with), and stops and removes the cluster when the shell exits.
# Set ROBOPT_TEST_POSTGRES yourself to use a server of your own instead.
#
# The cluster also speaks TLS, with a certificate for the name `localhost` only, signed by a
# throwaway CA: ROBOPT_TEST_POSTGRES_TLS names the directory holding that CA (ca.pem) and an
# unrelated one (other-ca.pem), for the tests of sslmode and sslrootcert.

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
  make_test_certificates "$PG_TEST_DIR/tls" || return 1
  [ "$(id -u)" = 0 ] && chown -R postgres "$PG_TEST_DIR/tls"
  local tls="-c ssl=on -c ssl_cert_file=$PG_TEST_DIR/tls/server.pem -c ssl_key_file=$PG_TEST_DIR/tls/server.key"
  # Enough connections for every test's servers at once (each server pools up to 16).
  "${as_owner[@]}" "$bin/pg_ctl" -D "$PG_TEST_DIR/data" -l "$PG_TEST_DIR/server.log" -w \
    -o "-c listen_addresses=127.0.0.1 -c port=$port -c unix_socket_directories=$PG_TEST_DIR -c max_connections=500 -c fsync=on $tls" \
    start >/dev/null || { cat "$PG_TEST_DIR/server.log"; return 1; }
  PG_TEST_BIN=$bin
  PG_TEST_OWNER=("${as_owner[@]}")
  trap stop_test_postgres EXIT
  export ROBOPT_TEST_POSTGRES="postgres://postgres@127.0.0.1:$port/postgres"
  export ROBOPT_TEST_POSTGRES_TLS="$PG_TEST_DIR/tls"
}

# A CA, a server certificate it signs for DNS name localhost (no IP address, so a
# connection to 127.0.0.1 passes verify-ca and fails verify-full), and an unrelated CA.
make_test_certificates() {
  local dir=$1
  if ! command -v openssl >/dev/null; then
    local sudo_cmd=""
    [ "$(id -u)" = 0 ] || sudo_cmd=sudo
    $sudo_cmd apt-get install -y -qq --no-install-recommends openssl >/dev/null \
      || { $sudo_cmd apt-get update -qq && $sudo_cmd apt-get install -y -qq --no-install-recommends openssl >/dev/null; }
  fi
  mkdir -p "$dir" && (
    cd "$dir" || exit 1
    for ca in ca other-ca; do
      openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 3 \
        -subj "/CN=robopt test $ca" -keyout "$ca.key" -out "$ca.pem" \
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null || exit 1
    done
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=localhost" \
      -keyout server.key -out server.csr 2>/dev/null || exit 1
    printf 'subjectAltName=DNS:localhost\nbasicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth\n' >server.ext
    openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 3 -extfile server.ext \
      -out server.pem 2>/dev/null || exit 1
    chmod 600 server.key
  ) || { echo "== PostgreSQL: could not make the test certificates"; return 1; }
}

stop_test_postgres() {
  if [ -n "${PG_TEST_DIR:-}" ] && [ -d "$PG_TEST_DIR/data" ]; then
    "${PG_TEST_OWNER[@]}" "$PG_TEST_BIN/pg_ctl" -D "$PG_TEST_DIR/data" -m immediate stop >/dev/null 2>&1 || true
    rm -rf "$PG_TEST_DIR"
  fi
}
