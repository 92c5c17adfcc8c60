# Prometheus operator: scrape /metrics of every replica behind the Service (its port named "http").
# The labels under metadata must match the serviceMonitorSelector of your Prometheus resource.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: tinypose
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: pose-service
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: tinypose
      app.kubernetes.io/component: pose-service
  endpoints:
    - port: http
      path: /metrics
      interval: 15s
      scrapeTimeout: 5s
