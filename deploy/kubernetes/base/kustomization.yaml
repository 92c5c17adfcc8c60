# The parts every deployment shares. Deploy an overlay, not this directory:
#   kubectl apply -k deploy/kubernetes/overlays/cpu       (the CPU image, the bundled model baked in)
#   kubectl apply -k deploy/kubernetes/overlays/jetson    (the Jetson image, a GPU, the model on a volume)
# First create the API key the pods read: see deploy/kubernetes/README.md.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
