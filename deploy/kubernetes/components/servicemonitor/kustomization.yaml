# Optional, for clusters with the Prometheus operator (its ServiceMonitor CRD). In an overlay:
#   components:
#     - ../../components/servicemonitor
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - servicemonitor.yaml
