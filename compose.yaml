# docker compose up -d        (one replica; see docs/deploy.md for several behind a load balancer)
services:
  exoserve:
    build: .
    image: exoserve:latest
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      EXOSERVE_WORKERS: "2"
      # EXOSERVE_API_KEY: "change-me"                # then every endpoint but /v1/health needs X-API-Key
      # EXOSERVE_CORS_ORIGINS: "https://lab.example"  # Unity WebGL builds
      # EXOSERVE_CONFIG: /config/lab.toml             # with the volume below
    # volumes:
    #   - ./lab-config:/config:ro
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/v1/health', timeout=2)"]
      interval: 2s
      timeout: 3s
      retries: 5
      start_period: 30s
    restart: unless-stopped
