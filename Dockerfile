FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY src ./src
COPY workers ./workers
RUN pip install --no-cache-dir ".[api]" "flower>=2.0"
# not inside the installed package: point hdmap at them (the migrations are in the wheel)
COPY models ./models
ENV HDMAP_MODELS_DIR=/app/models
