# TLS for the Ingresses of ../ingress.yaml: the same two, with a host, cert-manager's annotation
# (it makes the Secret exoserve-tls for the host, signed by the lab's CA: lab-issuer.yaml) and
# plain HTTP redirected to https. Applied after deploy/k8s/, these replace the plain Ingresses
# of the same names:
#   kubectl apply -f deploy/k8s/ && kubectl apply -f deploy/k8s/tls/
# Put your lab's name for the service in both hosts (the clients' URL: https://<host>, the
# stream wss://<host>/v1/plan/stream). Without cert-manager, make the Secret yourself (e.g. from
# scripts/lab-cert): kubectl create secret tls exoserve-tls --cert=server.crt --key=server.key,
# and leave out the cert-manager.io annotation and lab-issuer.yaml.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: exoserve
  labels: {app: exoserve}
  annotations:
    nginx.ingress.kubernetes.io/proxy-read-timeout: "120"  # the heaviest allowed trajectory takes seconds
    nginx.ingress.kubernetes.io/proxy-body-size: 4m  # EXOSERVE_MAX_BODY_BYTES (the controller's default is 1m)
    cert-manager.io/issuer: exoserve-lab-ca
    nginx.ingress.kubernetes.io/force-ssl-redirect: "true"
spec:
  ingressClassName: nginx
  tls:
    - hosts: [exoserve.lab.example]
      secretName: exoserve-tls
  rules:
    - host: exoserve.lab.example
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service: {name: exoserve, port: {name: http}}
---
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: exoserve-stream
  labels: {app: exoserve}
  annotations:
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"  # an idle stream stays open an hour
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"  # the same the other way
    cert-manager.io/issuer: exoserve-lab-ca
    nginx.ingress.kubernetes.io/force-ssl-redirect: "true"
spec:
  ingressClassName: nginx
  tls:
    - hosts: [exoserve.lab.example]
      secretName: exoserve-tls
  rules:
    - host: exoserve.lab.example
      http:
        paths:
          - path: /v1/plan/stream
            pathType: Exact
            backend:
              service: {name: exoserve, port: {name: http}}
