# Two exoserve replicas behind nginx; clients use port 8000:
#   docker compose -f deploy/compose.yaml up -d --build
# No API key: every endpoint is open to whoever reaches port 8000. With a key (a Docker secret):
# put it on the first line of deploy/api-key (git-ignored), readable by the image's user
# (chgrp 10001 deploy/api-key && chmod 0640 deploy/api-key), then add the key's file:
#   docker compose -f deploy/compose.yaml -f deploy/compose.key.yaml up -d --build
services:
  exoserve:
    build: ..
    image: exoserve:0.1.0  # exoserve.__version__ (tests/test_deploy.py)
    deploy:
      replicas: 2
    environment:
      EXOSERVE_WORKERS: "1"  # one worker per replica: /metrics then sees all of it
    expose: ["8000"]
    # As the Kubernetes manifests: nothing written but /tmp, no capabilities.
    read_only: true
    tmpfs: [/tmp]
    cap_drop: [ALL]
    security_opt: [no-new-privileges:true]
    restart: unless-stopped
  nginx:
    build: ./nginx
    ports: ["8000:8000"]
    depends_on:  # nginx starts once a replica answers its health check (the image's)
      exoserve:
        condition: service_healthy
    restart: unless-stopped
