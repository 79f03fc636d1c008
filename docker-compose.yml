# The IODA study platform for a crowd-sourced study: PostgreSQL, two app instances, nginx in front.
#
#   cp .env.example .env        # then set ADMIN_TOKEN, POSTGRES_PASSWORD, IODA_SERVER_NAME (and TLS, below)
#   docker compose up -d --build
#
# Participants and the admin API reach one origin, the proxy (ports 80 / 443): pages, API and the scene's
# websockets, sticky per participant on their token cookie. The app instances share the database, where the
# counterbalancing seats are assigned; a stopped instance's participants resume on the other one or after
# its restart. Secrets come from .env only (never commit it). README, "Operations", has backup and upgrades.

x-app-image: &app-image
  build: .
  image: ioda-study:local

services:
  db:
    image: postgres:16-bookworm
    environment:
      POSTGRES_USER: ioda
      POSTGRES_DB: ioda
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ioda -d ioda"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  app:
    <<: *app-image
    env_file: .env
    environment:
      # Inside the stack these are fixed; everything else (ADMIN_TOKEN, IODA_WRITER__*, ...) comes from .env.
      DATABASE_URL: postgresql+psycopg://ioda:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}@db:5432/ioda
      IODA_HOST: 0.0.0.0
      IODA_HTTP_PORT: "8000"
      IODA_VISER_PORT: "8080"
      IODA_DEV: "0"
      IODA_PUBLIC_URL: ${IODA_PUBLIC_URL:-http://localhost}
      # The proxy's X-Forwarded-Proto makes cookies Secure under TLS; only the proxy can reach the app.
      FORWARDED_ALLOW_IPS: "*"
    # The image's command is `ioda serve` with the demo study; add your own study files like this, or
    # install studies at run time through the admin API (POST /admin/studies), which every instance serves:
    # command: ["ioda", "serve", "--study", "/studies/my-study.yaml"]
    # volumes: ["./studies:/studies:ro"]
    depends_on:
      db:
        condition: service_healthy
    deploy:
      replicas: 2
    # SIGTERM pauses every participant and flushes every step before the process exits (see server/serving.py).
    stop_grace_period: 30s
    restart: unless-stopped

  # Renders the proxy's configuration from .env at every start (deploy/nginx/render.py, the same renderer the
  # tests use), into a volume the proxy reads. It exits when done.
  proxy-config:
    <<: *app-image
    command:
      - python
      - deploy/nginx/render.py
      - --out-dir=/srv/nginx
      - --served-from=/etc/nginx/conf.d
      - --tls-base=/etc/ioda/tls
    environment:
      IODA_PROXY_UPSTREAMS: app:8000  # resolves to every replica of `app`
      IODA_SERVER_NAME: ${IODA_SERVER_NAME:-localhost}
      IODA_TLS_CERTIFICATE: ${IODA_TLS_CERTIFICATE:-}
      IODA_TLS_CERTIFICATE_KEY: ${IODA_TLS_CERTIFICATE_KEY:-}
    volumes:
      - proxy-conf:/srv/nginx
    healthcheck:
      disable: true
    restart: "no"

  proxy:
    image: nginx:1.27-bookworm
    depends_on:
      proxy-config:
        condition: service_completed_successfully
      app:
        condition: service_healthy
    ports:
      - "${IODA_PROXY_HTTP_PORT:-80}:80"
      - "${IODA_PROXY_HTTPS_PORT:-443}:443"
    volumes:
      - proxy-conf:/etc/nginx/conf.d:ro
      - ${IODA_TLS_DIR:-./deploy/tls}:/etc/ioda/tls:ro
    restart: unless-stopped

volumes:
  pgdata:
  proxy-conf:
