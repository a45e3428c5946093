# For the ingress-nginx controller: the same timeouts and body size as deploy/nginx/exoserve.conf
# (tests/test_deploy.py compares them). Two Ingresses, as that file has two locations: an
# annotation applies to every path of its Ingress. TLS: deploy/k8s/tls/ (the same two, with a host
# and a certificate from cert-manager; docs/deploy.md, "TLS").
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: exoserve
  labels: {app: exoserve}
  annotations:
    nginx.ingress.kubernetes.io/proxy-read-timeout: "120"  # the heaviest allowed trajectory takes seconds
    nginx.ingress.kubernetes.io/proxy-body-size: 4m  # EXOSERVE_MAX_BODY_BYTES (the controller's default is 1m)
spec:
  ingressClassName: nginx
  rules:
    - http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service: {name: exoserve, port: {name: http}}
---
# The WebSocket stream: the controller upgrades the connection by itself; without these an idle
# stream would be closed after the controller's default 60 s.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: exoserve-stream
  labels: {app: exoserve}
  annotations:
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"  # an idle stream stays open an hour
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"  # the same the other way
spec:
  ingressClassName: nginx
  rules:
    - http:
        paths:
          - path: /v1/plan/stream
            pathType: Exact
            backend:
              service: {name: exoserve, port: {name: http}}
