# Sourced by .ci/run: a throwaway PostgreSQL server for the database tests, on a free
# loopback port, its data in a temporary folder, stopped and removed when the shell exits.
# Exports CALLOSUM_TEST_PG_URL (the tests skip PostgreSQL, saying why, without it).
pg_bin=${PG_BIN:-/usr/lib/postgresql/15/bin}
if [ ! -x "$pg_bin/initdb" ] || { [ "$(id -u)" = 0 ] && ! id -u postgres >/dev/null 2>&1; }; then
    echo "no PostgreSQL binaries in $pg_bin (or no postgres user to run them as root): PostgreSQL tests will be skipped" >&2
    return 0
fi
pg_dir=$(mktemp -d)
pg_as=()
if [ "$(id -u)" = 0 ]; then  # initdb refuses to run as root
    chown postgres "$pg_dir"
    pg_as=(runuser -u postgres --)
fi
pg_port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"${pg_as[@]}" "$pg_bin/initdb" -D "$pg_dir/data" -U callosum --auth=trust -E UTF8 >/dev/null
"${pg_as[@]}" "$pg_bin/pg_ctl" -D "$pg_dir/data" -l "$pg_dir/log" -w start \
    -o "-p $pg_port -k $pg_dir -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=200" >/dev/null
trap '"${pg_as[@]}" "$pg_bin/pg_ctl" -D "$pg_dir/data" -m immediate stop >/dev/null; rm -rf "$pg_dir"' EXIT
export CALLOSUM_TEST_PG_URL="postgresql+psycopg://callosum@127.0.0.1:$pg_port/postgres"
