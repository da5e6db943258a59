# Override for the Raspberry Pi with the real arm: host networking for the service (the
# SocketCAN interface lives in the host's network namespace) and the commissioning file
# (calibration + limits). The service then listens on the compose network's gateway address
# only (the host's side of that bridge), where the TLS proxy reaches it; the clinic network
# still reaches it through the proxy alone.
services:
  service:
    network_mode: host
    environment:
      REHAB_ROBOT: can
      REHAB_HOST: 172.28.0.1
      REHAB_CAN_CHANNEL: ${REHAB_CAN_CHANNEL:-can0}
      REHAB_COMMISSIONING_FILE: /config/commissioning.json
      REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@127.0.0.1:5432/rehab
    volumes:
      - ${REHAB_COMMISSIONING_DIR:?set REHAB_COMMISSIONING_DIR}:/config:ro
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://172.28.0.1:8000/api/health')"]
  proxy:
    environment:
      REHAB_UPSTREAM: 172.28.0.1:8000
      REHAB_GATE_UPSTREAM: 172.28.0.1:8001
  db:
    ports:
      - "127.0.0.1:5432:5432"
