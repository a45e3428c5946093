# A lab's own certificate authority in cert-manager (https://cert-manager.io, installed in the
# cluster): a self-signed Issuer makes the CA's certificate (the Secret exoserve-lab-ca), and the
# Issuer exoserve-lab-ca signs the Ingresses' certificates with it (ingress.yaml beside this
# file). The clients trust the CA's certificate:
#   kubectl get secret exoserve-lab-ca -o jsonpath='{.data.ca\.crt}' | base64 -d > ca.crt
# With a public name, a ClusterIssuer of ACME (Let's Encrypt) replaces this file: then change
# ingress.yaml's annotation to cert-manager.io/cluster-issuer: <its name>.
apiVersion: cert-manager.io/v1
kind: Issuer
metadata:
  name: exoserve-selfsigned
  labels: {app: exoserve}
spec:
  selfSigned: {}
---
apiVersion: cert-manager.io/v1
kind: Certificate
metadata:
  name: exoserve-lab-ca
  labels: {app: exoserve}
spec:
  isCA: true
  commonName: exoserve lab CA
  secretName: exoserve-lab-ca
  duration: 87600h  # ten years: the clients trust this one certificate
  privateKey: {algorithm: ECDSA, size: 256}
  issuerRef: {name: exoserve-selfsigned, kind: Issuer, group: cert-manager.io}
---
apiVersion: cert-manager.io/v1
kind: Issuer
metadata:
  name: exoserve-lab-ca
  labels: {app: exoserve}
spec:
  ca: {secretName: exoserve-lab-ca}
