# Voluntary disruptions (a node drained, a cluster upgrade) leave at least one replica serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: exoserve
  labels: {app: exoserve}
spec:
  minAvailable: 1
  selector:
    matchLabels: {app: exoserve}
