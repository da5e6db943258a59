# Override for the Raspberry Pi with the real arm: host networking (the SocketCAN interface
# lives in the host's network namespace) and the commissioning file (calibration + limits).
services:
  service:
    network_mode: host
    environment:
      REHAB_ROBOT: can
      REHAB_CAN_CHANNEL: ${REHAB_CAN_CHANNEL:-can0}
      REHAB_COMMISSIONING_FILE: /config/commissioning.json
      REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@127.0.0.1:5432/rehab
    volumes:
      - ${REHAB_COMMISSIONING_DIR:?set REHAB_COMMISSIONING_DIR}:/config:ro
  db:
    ports:
      - "127.0.0.1:5432:5432"
