# With an API key: every endpoint but /v1/health, /metrics and /docs needs header X-API-Key (the
# stream: the header or ?api_key=; EXOSERVE_OPEN_ENDPOINTS="" closes /metrics and /docs too).
# The key is a Docker secret, read from deploy/api-key (first line), so it is in no environment
# (docker inspect) and no command line:
#   docker compose -f deploy/compose.yaml -f deploy/compose.key.yaml up -d --build
services:
  exoserve:
    environment:
      EXOSERVE_API_KEY_FILE: /run/secrets/exoserve_api_key
    secrets: [exoserve_api_key]
secrets:
  exoserve_api_key:
    file: ./api-key  # beside deploy/compose.yaml, the first file given
