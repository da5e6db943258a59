# Clinic deployment: a TLS proxy (Caddy), the service (simulated arm by default) and PostgreSQL.
# Only the proxy publishes ports (443, and 80 to redirect); the service and the database are
# reachable from the compose network only. Passwords and cookies never cross the clinic network
# in clear text; the session cookie is Secure; HSTS is set.
# Required secrets come from the environment (or an .env file next to this file):
#   REHAB_SECRET_KEY (>= 32 random bytes), POSTGRES_PASSWORD, REHAB_ADMIN_PASSWORD (>= 12 chars).
# The address browsers use: REHAB_SITE (default localhost; e.g. rehab.clinic.example). TLS:
# Caddy's internal CA by default (install its root on the browsers once; see Caddyfile), or the
# clinic's certificates: REHAB_TLS="/certs/cert.pem /certs/key.pem" REHAB_TLS_CERT_DIR=/path.
# The browsers' origin is https://$REHAB_SITE (port 443); to publish the proxy on another port,
# change both its "ports" entry and the service's REHAB_ALLOWED_ORIGINS (https://<site>:<port>).
# Real arm on the Pi: docker-compose -f docker-compose.yml -f docker-compose.can.yml up -d
services:
  proxy:
    image: caddy:2
    depends_on:
      service:
        condition: service_healthy
    environment:
      REHAB_SITE: ${REHAB_SITE:-localhost}
      REHAB_TLS: ${REHAB_TLS:-internal}
    ports:
      - "443:443"
      - "80:80"
    volumes:
      - ./Caddyfile:/etc/caddy/Caddyfile:ro
      - caddydata:/data
      - ${REHAB_TLS_CERT_DIR:-./.no-certs}:/certs:ro
    restart: unless-stopped
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: rehab
      POSTGRES_DB: rehab
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
    command: ["postgres", "-c", "synchronous_commit=on", "-c", "fsync=on"]
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U rehab -d rehab"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped
  service:
    build: .
    depends_on:
      db:
        condition: service_healthy
    environment:
      REHAB_ROBOT: ${REHAB_ROBOT:-sim}
      REHAB_SECRET_KEY: ${REHAB_SECRET_KEY:?set REHAB_SECRET_KEY (>= 32 random bytes)}
      REHAB_ADMIN_PASSWORD: ${REHAB_ADMIN_PASSWORD:?set REHAB_ADMIN_PASSWORD}
      REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@db:5432/rehab
      # Behind the TLS proxy: Secure cookie and HSTS, the browsers' origin, and the proxy's
      # forwarding headers believed from the compose network only.
      REHAB_COOKIE_SECURE: "true"
      REHAB_ALLOWED_ORIGINS: https://${REHAB_SITE:-localhost}
      REHAB_TRUSTED_PROXIES: 172.28.0.0/24
      # The e-stop gate (its own process, out of the web service's way): the proxy routes
      # /gate/* to it, so browsers reach it at their own origin.
      REHAB_GATE_PORT: "8001"
      REHAB_GATE_URL: /gate/estop
    expose:
      - "8000"
      - "8001"
    volumes:
      - servicedata:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped
networks:
  default:
    ipam:
      config:
        - subnet: 172.28.0.0/24
volumes:
  pgdata:
  servicedata:
  caddydata:
