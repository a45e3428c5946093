# The lab's LAN: one container that a headset on the lab's network can reach, a key required.
#   openssl rand -hex 24 > deploy/api-key   # first line: the key (git-ignored); the headset's
#   chgrp 10001 deploy/api-key && chmod 0640 deploy/api-key   # Unity settings take the same key
#   docker compose -f deploy/compose.lan.yaml up -d --build
# It publishes port 8000 on every interface of the lab PC (LAN_ADDRESS=192.168.1.20 binds one).
# Without the key file it does not start (the service refuses a missing api_key_file), and
# /metrics and /docs are closed to callers without the key (EXOSERVE_OPEN_ENDPOINTS="").
# A native headset app (Android, Windows) sends no Origin and needs nothing more; a Unity WebGL
# build served from a page needs that page's origin in EXOSERVE_CORS_ORIGINS (comma-separated,
# e.g. EXOSERVE_CORS_ORIGINS=http://192.168.1.20:8080 in the shell that runs compose). The key
# travels in clear over plain HTTP: on a network you do not control, put TLS in front
# (docs/deploy.md, "TLS").
services:
  exoserve:
    build: ..
    image: exoserve:0.1.0  # exoserve.__version__ (tests/test_deploy.py)
    ports:
      - "${LAN_ADDRESS:-0.0.0.0}:8000:8000"
    environment:
      EXOSERVE_WORKERS: "2"
      EXOSERVE_API_KEY_FILE: /run/secrets/exoserve_api_key
      EXOSERVE_OPEN_ENDPOINTS: ""
      EXOSERVE_CORS_ORIGINS: "${EXOSERVE_CORS_ORIGINS:-}"
    secrets: [exoserve_api_key]
    read_only: true  # as the Kubernetes manifests: nothing written but /tmp, no capabilities
    tmpfs: [/tmp]
    cap_drop: [ALL]
    security_opt: [no-new-privileges:true]
    restart: unless-stopped
secrets:
  exoserve_api_key:
    file: ./api-key  # beside this file
