# The IODA study platform: `ioda serve` (FastAPI + the viser scene) as a non-root user.
# Migrations are applied on start (the app's lifespan runs Alembic's upgrade; concurrent instances take turns).
#   docker build -t ioda-study .          # or: docker compose up -d --build (docker-compose.yml)
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    IODA_HOST=0.0.0.0
WORKDIR /app

# Dependencies first, in a layer that changes only with the lock file. The direct dependencies come from
# pyproject.toml, every version from requirements.lock; its torch==2.13.0+cpu exists only on PyTorch's CPU index,
# so pip takes the CPU build from there and never the multi-gigabyte CUDA one from PyPI.
COPY pyproject.toml requirements.lock ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && pip install --extra-index-url https://download.pytorch.org/whl/cpu -c requirements.lock -r /tmp/requirements.txt \
    && python -c "import torch; assert torch.__version__ == '2.13.0+cpu', torch.__version__" \
    && rm /tmp/requirements.txt

# The code, editable: the server reads frontend_assets/ and the artefacts beside its packages.
COPY . .
RUN pip install --no-deps -e . \
    && useradd --system --uid 10001 --user-group --home-dir /app --shell /usr/sbin/nologin ioda \
    && mkdir -p /app/var /srv/nginx \
    && chown ioda:ioda /app/var /srv/nginx
USER ioda

EXPOSE 8000
# 200 once migrated, the studies loaded and the scene server running; 503 while starting or stopping.
HEALTHCHECK --interval=10s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('IODA_HTTP_PORT', '8000'), timeout=4)"]
# SIGTERM (docker stop) pauses the participants, flushes every step and exits 0.
STOPSIGNAL SIGTERM
CMD ["ioda", "serve"]
