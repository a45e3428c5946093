# Two exoserve replicas behind nginx: docker compose -f deploy/compose.yaml up -d --build
# (build the exoserve image first: docker build -t exoserve:latest .). Clients use port 8000.
services:
  exoserve:
    image: exoserve:latest
    deploy:
      replicas: 2
    environment:
      EXOSERVE_WORKERS: "1"   # one worker per replica: /metrics then sees all of it
      EXOSERVE_API_KEY: "${EXOSERVE_API_KEY:-}"
    expose: ["8000"]
    restart: unless-stopped
  nginx:
    build: ./nginx
    ports: ["8000:8000"]
    depends_on: [exoserve]
    restart: unless-stopped
