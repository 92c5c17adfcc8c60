# Replicas follow CPU: a replica's CPU use grows with the frames it serves until its cores are busy, so
# 70 % of the request is about 70 % of its throughput. Needs metrics-server. The option that follows the
# load itself, the in-flight gauge through the Prometheus adapter, is components/inflight-autoscaling.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: tinypose
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: pose-service
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: tinypose
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
