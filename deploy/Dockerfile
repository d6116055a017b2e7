# One image for every mimic service; docker-compose.yml picks the service with its command (`docker compose up
# --build` builds it). By hand, from the repository root (.dockerignore keeps the context to what is copied here):
#   docker build -f deploy/Dockerfile -t mimic .
# The services run as uid 1000 (user mimic): the secrets compose mounts must belong to it
# (`mimic secrets --out deploy/secrets --tls --owner 1000`).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/tmp/numba \
    MPLCONFIGDIR=/tmp/matplotlib \
    MIMIC_DATA_DIR=/data

WORKDIR /app
COPY pyproject.toml ./
COPY shared ./shared
COPY services ./services
RUN pip install . \
    && useradd --create-home --uid 1000 mimic \
    && mkdir -p /data/demos /data/models \
    && chown -R mimic /data

USER mimic
CMD ["python", "-m", "services.router"]
