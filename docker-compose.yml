# Local stack: PostGIS, Redis, MinIO (S3) and the hdmap worker.
# The tests do not use this file (they start services directly); it is for laptops and demos.
services:
  db:
    image: postgis/postgis:15-3.4
    environment:
      POSTGRES_USER: postgres
      POSTGRES_HOST_AUTH_METHOD: trust
      POSTGRES_DB: hdmap
    ports: ["5432:5432"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U postgres"]
      interval: 5s
      retries: 10
  redis:
    image: redis:7
    ports: ["6379:6379"]
  minio:
    image: minio/minio:latest
    command: server /data --console-address ":9001"
    environment:
      MINIO_ROOT_USER: hdmap
      MINIO_ROOT_PASSWORD: hdmap-secret
    ports: ["9000:9000", "9001:9001"]
  migrate:  # creates or upgrades the map schema, then exits
    build:
      context: .
      dockerfile: Dockerfile
    command: hdmap db upgrade --map postgresql://postgres@db:5432/hdmap
    depends_on:
      db: {condition: service_healthy}
  worker:
    build:
      context: .
      dockerfile: Dockerfile
    command: celery -A workers.app worker -Q bundles --loglevel=info
    environment:
      HDMAP_DATABASE_URL: postgresql+psycopg://postgres@db:5432/hdmap
      HDMAP_MAP_URL: postgresql://postgres@db:5432/hdmap
      HDMAP_S3_ACCESS_KEY: hdmap
      HDMAP_S3_SECRET_KEY: hdmap-secret
      HDMAP_REDIS_URL: redis://redis:6379/0
      HDMAP_S3_ENDPOINT_URL: http://minio:9000
      AWS_ACCESS_KEY_ID: hdmap
      AWS_SECRET_ACCESS_KEY: hdmap-secret
    depends_on:
      db: {condition: service_healthy}
      redis: {condition: service_started}
      minio: {condition: service_started}
      migrate: {condition: service_completed_successfully}
