# One container: docker compose up -d --build. Several behind a load balancer, with the key as
# a Docker secret: deploy/compose.yaml (docs/deploy.md). The health check is the image's.
services:
  exoserve:
    build: .
    image: exoserve:0.1.0  # exoserve.__version__ (tests/test_deploy.py)
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      EXOSERVE_WORKERS: "2"
      # EXOSERVE_API_KEY: "change-me"                # then every endpoint but /v1/health, /metrics, /docs needs X-API-Key
      # EXOSERVE_CORS_ORIGINS: "https://lab.example"  # Unity WebGL builds
      # EXOSERVE_CONFIG: /config/lab.toml             # with the volume below
    # volumes:
    #   - ./lab-config:/config:ro
    read_only: true  # as the Kubernetes manifests: nothing written but /tmp, no capabilities
    tmpfs: [/tmp]
    cap_drop: [ALL]
    security_opt: [no-new-privileges:true]
    restart: unless-stopped
