# exoserve on Kubernetes (docs/deploy.md). First the key, from a file whose first line is it:
#   kubectl create secret generic exoserve-api-key --from-file=api-key=./api-key
# then: kubectl apply -f deploy/k8s/
# The image is tagged with the package version (exoserve.__version__, checked by
# tests/test_deploy.py): docker build -t exoserve:0.1.0 . and push it where the cluster pulls
# from (then write that registry's name in front of it here).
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
      # Without this, Kubernetes gives the pod EXOSERVE_PORT=tcp://<ip>:8000 and
      # EXOSERVE_SERVICE_HOST, ... for the Service named exoserve: not settings, so the service
      # would refuse to start.
      enableServiceLinks: false
      automountServiceAccountToken: false  # the service never calls the Kubernetes API
      # SIGTERM stops the service in about 1.5 s (docs/api.md); with the preStop pause below
      # that is about 6.5 s of these 15.
      terminationGracePeriodSeconds: 15
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001  # the image's user
        runAsGroup: 10001
        fsGroup: 10001  # the Secret's file is group-readable only (defaultMode 0440)
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: exoserve
          image: exoserve:0.1.0
          imagePullPolicy: IfNotPresent
          # Host 0.0.0.0 and port 8000 are the image's (EXOSERVE_HOST, EXOSERVE_PORT).
          command: [exoserve, serve]
          args:
            - --config=/etc/exoserve/params.toml  # the ConfigMap exoserve-params
            - --api-key-file=/run/secrets/exoserve/api-key  # the Secret exoserve-api-key
          ports:
            - {name: http, containerPort: 8000}
          env:
            - {name: EXOSERVE_WORKERS, value: "1"}  # one per pod: /metrics then sees all of it
            # The default (one per core, at most 4) counts the node's cores, not this pod's
            # CPU limit; each takes about 80 MiB by PSS (134 MiB RSS; docs/deploy.md).
            - {name: EXOSERVE_BULK_PROCESSES, value: "2"}
          securityContext:
            runAsNonRoot: true
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: [ALL]}
            seccompProfile: {type: RuntimeDefault}
          volumeMounts:
            - {name: params, mountPath: /etc/exoserve, readOnly: true}
            - {name: api-key, mountPath: /run/secrets/exoserve, readOnly: true}
            - {name: tmp, mountPath: /tmp}  # the working directory; serve --viewer writes its URDF here
          resources:
            requests: {cpu: "1", memory: 600Mi}
            limits: {cpu: "2", memory: 1Gi}
          # /v1/health is answered however busy the worker is (docs/deploy.md): a probe that
          # fails means the process is stuck or gone. The model builds in about 1 s; the
          # startup probe allows a minute on a slow node before the liveness probe takes over.
          startupProbe:
            httpGet: {path: /v1/health, port: http}
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 30
          readinessProbe:
            httpGet: {path: /v1/health, port: http}
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /v1/health, port: http}
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          lifecycle:
            # A terminating pod leaves the Service's and the Ingress's endpoints while it still
            # serves: requests sent in those seconds are answered, not refused.
            preStop:
              exec: {command: [sleep, "5"]}
      volumes:
        - name: params
          configMap:
            name: exoserve-params
            items: [{key: params.toml, path: params.toml}]
        - name: api-key
          secret:
            secretName: exoserve-api-key
            defaultMode: 0440
            items: [{key: api-key, path: api-key}]
        - name: tmp
          emptyDir: {sizeLimit: 64Mi}
