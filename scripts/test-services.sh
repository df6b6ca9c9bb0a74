#!/usr/bin/env bash
# Make sure what the tests talk to is there: PostgreSQL with the PostGIS extension available,
# and Redis answering on 127.0.0.1:6379. Installs PostGIS with apt when missing.
set -euo pipefail
pg_host="${PGHOST:-127.0.0.1}"
if ! pg_isready -q -h "$pg_host" -p 5432 2>/dev/null; then
  echo "== starting PostgreSQL"
  pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -1)" main start || true
  for _ in $(seq 1 30); do pg_isready -q -h "$pg_host" -p 5432 && break; sleep 1; done
fi
have_postgis="$(psql -U postgres -h "$pg_host" -tAc \
  "select count(*) from pg_available_extensions where name='postgis'" 2>/dev/null || echo 0)"
if [ "$have_postgis" != "1" ]; then
  ver="$(psql -U postgres -h "$pg_host" -tAc 'show server_version_num' | cut -c1-2)"
  echo "== installing PostGIS for PostgreSQL $ver (apt)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -q "postgresql-${ver}-postgis-3" >/dev/null \
    || { apt-get update -q >/dev/null && apt-get install -y -q "postgresql-${ver}-postgis-3" >/dev/null; }
fi
if ! redis-cli -h 127.0.0.1 -p 6379 ping >/dev/null 2>&1; then
  echo "== starting Redis"
  redis-server --daemonize yes --bind 127.0.0.1 --port 6379 --save "" --appendonly no \
    --dir /tmp --logfile /tmp/hdmap-redis.log
  for _ in $(seq 1 20); do redis-cli ping >/dev/null 2>&1 && break; sleep 0.5; done
fi
