apiVersion: apps/v1
kind: Deployment
metadata:
  name: exoserve
  labels: {app: exoserve}
spec:
  replicas: 2
  selector:
    matchLabels: {app: exoserve}
  template:
    metadata:
      labels: {app: exoserve}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: exoserve
          image: exoserve:latest
          imagePullPolicy: IfNotPresent
          ports:
            - {name: http, containerPort: 8000}
          env:
            - {name: EXOSERVE_WORKERS, value: "1"}
          resources:
            requests: {cpu: "1", memory: 600Mi}
            limits: {cpu: "2", memory: 1Gi}
          readinessProbe:
            httpGet: {path: /v1/health, port: http}
            initialDelaySeconds: 3
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /v1/health, port: http}
            initialDelaySeconds: 15
            periodSeconds: 10
            failureThreshold: 3
