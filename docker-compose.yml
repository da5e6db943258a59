# Clinic deployment: the service (simulated arm by default) and PostgreSQL.
# Required secrets come from the environment (or an .env file next to this file):
#   REHAB_SECRET_KEY (>= 32 random bytes), POSTGRES_PASSWORD, REHAB_ADMIN_PASSWORD (>= 12 chars).
# Real arm on the Pi: docker-compose -f docker-compose.yml -f docker-compose.can.yml up -d
services:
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
      REHAB_COOKIE_SECURE: ${REHAB_COOKIE_SECURE:-false}
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - servicedata:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped
volumes:
  pgdata:
  servicedata:
