# Voluntary disruptions (node drains, upgrades) take down one replica at a time; each drains gracefully.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: tinypose
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: pose-service
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: tinypose
