# The therapist service (simulated arm unless REHAB_ROBOT=can). Research use only.
FROM python:3.11-slim
WORKDIR /app
# Debian's pango and a font for the PDF progress report (WeasyPrint)
RUN apt-get update && apt-get install -y --no-install-recommends libpango-1.0-0 \
    libpangoft2-1.0-0 fonts-dejavu-core && rm -rf /var/lib/apt/lists/*
COPY pyproject.toml constraints.txt README.md ./
COPY hardware hardware
COPY backend backend
COPY frontend frontend
RUN pip install --no-cache-dir -c constraints.txt . && useradd -r -u 10001 rehab \
    && mkdir /data && chown rehab /data
USER rehab
# Listening on every interface of the container: REHAB_ALLOWED_ORIGINS (the address browsers
# use, e.g. https://rehab.clinic.example) must be given, or the service refuses to start.
# docker-compose.yml sets it and puts the TLS proxy in front.
ENV REHAB_HOST=0.0.0.0 REHAB_DATA_DIR=/data REHAB_FRONTEND_DIR=/app/frontend
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --retries=5 \
  CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/api/health')"
CMD ["python", "-m", "backend"]
