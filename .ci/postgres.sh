# A throw-away PostgreSQL 15 server for the tests, on a loopback port in a
# temporary directory. Source this file, then `pg_start` (exports
# MPFLOW_TEST_PG) and `pg_stop`. Debian's binaries run as the `postgres` user
# (initdb refuses root); they are installed if missing.
pg_bin=/usr/lib/postgresql/15/bin

pg_start() {
  if [ ! -x "$pg_bin/initdb" ]; then
    echo "installing PostgreSQL (Debian's postgresql package)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql > /dev/null
  fi
  pg_dir=$(mktemp -d /tmp/mpflow-pg.XXXXXX)
  chown postgres "$pg_dir"
  pg_port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
  runuser -u postgres -- "$pg_bin/initdb" -D "$pg_dir/data" -A trust -U postgres > "$pg_dir/initdb.log" 2>&1 \
    || { cat "$pg_dir/initdb.log"; return 1; }
  # Test-only settings: durability off (a crash loses a throw-away database), room for parallel tests.
  runuser -u postgres -- "$pg_bin/pg_ctl" -D "$pg_dir/data" -w -l "$pg_dir/server.log" \
    -o "-p $pg_port -k $pg_dir -c listen_addresses=127.0.0.1 -c max_connections=300 -c fsync=off -c synchronous_commit=off -c full_page_writes=off" \
    start > /dev/null || { cat "$pg_dir/server.log"; return 1; }
  export MPFLOW_TEST_PG="postgres://postgres@127.0.0.1:$pg_port/postgres"
  echo "PostgreSQL 15 on 127.0.0.1:$pg_port (MPFLOW_TEST_PG=$MPFLOW_TEST_PG)"
}

pg_stop() {
  if [ -n "${pg_dir:-}" ] && [ -d "$pg_dir/data" ]; then
    runuser -u postgres -- "$pg_bin/pg_ctl" -D "$pg_dir/data" -m fast stop > /dev/null 2>&1 || true
    rm -rf "$pg_dir"
  fi
  pg_dir=
}
