# One image for every mimic service; docker-compose.yml picks the service with its command.
#   docker build -f deploy/Dockerfile -t mimic .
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
