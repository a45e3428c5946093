# TLS in front of the replicas of compose.yaml: nginx serves https:// and wss:// on port 8443 and
# refuses plain HTTP on 8000 (426, so a key never travels in clear). For a lab, a self-signed
# authority and a certificate for the lab PC's address and name (git-ignored deploy/tls/):
#   scripts/lab-cert --out deploy/tls 192.168.1.20 lab-pc.local
#   docker compose -f deploy/compose.yaml -f deploy/compose.key.yaml -f deploy/compose.tls.yaml up -d --build
# Then give the clients deploy/tls/ca.crt to trust (never ca.key) and https://192.168.1.20:8443
# (docs/deploy.md, "TLS"; the Unity settings: the package's manual). A certificate of your own
# (e.g. from your institution's CA): put it and its key at deploy/tls/server.crt and server.key.
services:
  nginx:
    ports: ["8443:8443"]
    volumes:
      - ./nginx/tls.conf:/etc/nginx/exoserve-tls/tls.conf:ro
    secrets: [exoserve_tls_crt, exoserve_tls_key]
secrets:
  exoserve_tls_crt:
    file: ./tls/server.crt  # beside deploy/compose.yaml, the first file given
  exoserve_tls_key:
    file: ./tls/server.key
