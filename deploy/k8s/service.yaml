apiVersion: v1
kind: Service
metadata:
  name: exoserve
  labels: {app: exoserve}
spec:
  selector: {app: exoserve}
  ports:
    - {name: http, port: 8000, targetPort: http}
