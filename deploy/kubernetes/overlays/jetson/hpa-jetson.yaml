# One replica per device: the upper bound is the number of Jetson nodes. CPU is a weak signal on a GPU
# replica; components/inflight-autoscaling scales on the requests in flight instead.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: tinypose
spec:
  minReplicas: 1
  maxReplicas: 4
