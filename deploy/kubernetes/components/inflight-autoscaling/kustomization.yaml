# Optional: the HPA follows the in-flight gauge through the Prometheus adapter rather than CPU (better on
# GPU replicas, whose CPU says little about their load). Needs Prometheus scraping the pods (for example
# components/servicemonitor) and the adapter's rule from deploy/kubernetes/README.md. In an overlay:
#   components:
#     - ../../components/inflight-autoscaling
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - path: hpa-inflight.yaml
