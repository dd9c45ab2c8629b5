# pHRI Clinic server image. Build from the repository root (docker compose does):
#   docker build -f docker/Dockerfile -t phri-clinic .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# The source stays in /app (root-owned, read-only to the app) and is installed in editable mode:
# the dashboard in web/ is served from beside the server package, not from inside it.
WORKDIR /app
COPY pyproject.toml README.md ./
COPY controller ./controller
COPY server ./server
COPY migrations ./migrations
COPY benchmarks ./benchmarks
COPY web ./web
RUN pip install -e .

COPY docker/entrypoint.sh /usr/local/bin/phri-entrypoint
RUN chmod 0755 /usr/local/bin/phri-entrypoint \
    && useradd --create-home --uid 10001 phri \
    && mkdir -p /data && chown phri:phri /data

USER phri
WORKDIR /home/phri
ENV PHRI_DATA_DIR=/data \
    PHRI_HOST=0.0.0.0 \
    PHRI_PORT=8000 \
    PHRI_VISER_PORT=8080
VOLUME ["/data"]
EXPOSE 8000 8080

HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=3)"]

# Migrations first (phri db upgrade), then the server in the foreground as PID 1's child.
ENTRYPOINT ["phri-entrypoint"]
CMD ["phri", "serve"]
