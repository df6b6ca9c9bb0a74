# The full stack on one host: PostGIS, Redis (AOF on), MinIO (S3) with its bucket, the API,
# perception and mapping workers, Flower. `docker compose up --build`, then
#   docker compose exec api hdmap keys create --role admin
# and open http://localhost:8000/v1/docs (Flower: http://localhost:5555, user hdmap).
# Scale workers with `docker compose up --scale perception=4`; on other machines run the same
# image with the same HDMAP_* variables (docs/deployment.md). Docker does not run in the tests:
# tests/unit/test_compose.py validates this file against the Compose schema and the code.
x-hdmap-env: &hdmap-env
  HDMAP_MAP_URL: postgresql://postgres@db:5432/hdmap
  HDMAP_REDIS_URL: redis://redis:6379/0
  HDMAP_S3_ENDPOINT_URL: http://minio:9000
  HDMAP_S3_BUCKET: hdmap-bundles
  HDMAP_S3_ACCESS_KEY: hdmap
  HDMAP_S3_SECRET_KEY: hdmap-secret
  HDMAP_DATA_DIR: /var/lib/hdmap  # upload spools (keep on a volume: uploads resume from it)
  HDMAP_HOST: 0.0.0.0

services:
  db:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: postgres
      POSTGRES_HOST_AUTH_METHOD: trust
      POSTGRES_DB: hdmap
    volumes: ["pgdata:/var/lib/postgresql/data"]
    ports: ["5432:5432"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U postgres"]
      interval: 5s
      retries: 10
  redis:
    image: redis:7
    # AOF: queued tasks survive a restart (celery#1789); never evict a task
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "everysec",
              "--maxmemory-policy", "noeviction"]
    volumes: ["redisdata:/data"]
    ports: ["6379:6379"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10
  minio:
    image: minio/minio:latest
    command: server /data --console-address ":9001"
    environment:
      MINIO_ROOT_USER: hdmap
      MINIO_ROOT_PASSWORD: hdmap-secret
    volumes: ["miniodata:/data"]
    ports: ["9000:9000", "9001:9001"]
    healthcheck:
      test: ["CMD", "mc", "ready", "local"]
      interval: 5s
      retries: 10
  buckets:  # creates the bucket, then exits (hdmap's reaper aborts the multipart uploads of
    #          uploads that expire, so abandoned parts do not pile up)
    image: minio/mc:latest
    depends_on:
      minio: {condition: service_healthy}
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >
        mc alias set local http://minio:9000 hdmap hdmap-secret &&
        mc mb --ignore-existing local/hdmap-bundles
  migrate:  # creates or upgrades the schema, then exits
    build: {context: ., dockerfile: Dockerfile}
    command: hdmap db upgrade --map postgresql://postgres@db:5432/hdmap
    depends_on:
      db: {condition: service_healthy}
  api:
    build: {context: ., dockerfile: Dockerfile}
    command: hdmap serve --workers 0 --port 8000
    environment: *hdmap-env
    volumes: ["spool:/var/lib/hdmap"]
    ports: ["8000:8000"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz')"]
      interval: 10s
      retries: 10
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}
      buckets: {condition: service_completed_successfully}
  perception:  # GPU-capable: give it the GPU with `deploy.resources` on a GPU host
    build: {context: ., dockerfile: Dockerfile}
    command: hdmap worker --queues perception --concurrency 2
    environment: *hdmap-env
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}
      buckets: {condition: service_completed_successfully}
  mapping:  # database-bound
    build: {context: ., dockerfile: Dockerfile}
    command: hdmap worker --queues mapping --concurrency 2
    environment: *hdmap-env
    depends_on:
      migrate: {condition: service_completed_successfully}
      redis: {condition: service_healthy}
  flower:
    build: {context: ., dockerfile: Dockerfile}
    command: celery -A workers.app flower --port=5555 --basic-auth=hdmap:hdmap-secret
    environment: *hdmap-env
    ports: ["5555:5555"]
    depends_on:
      redis: {condition: service_healthy}

volumes:
  pgdata:
  redisdata:
  miniodata:
  spool:
