# Scale on the requests each replica is serving (the gauge tinypose_in_flight_requests) instead of CPU.
# At concurrency 4 a replica's engine is saturated (micro-batches of up to 4), so 3 in flight on average
# keeps some headroom. The metric reaches the HPA through the Prometheus adapter (custom.metrics.k8s.io);
# its rule is in deploy/kubernetes/README.md.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: tinypose
spec:
  metrics:
    - type: Pods
      pods:
        metric:
          name: tinypose_in_flight_requests
        target:
          type: AverageValue
          averageValue: "3"
