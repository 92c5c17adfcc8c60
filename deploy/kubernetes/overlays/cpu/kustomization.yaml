# CPU nodes: the image of docker/Dockerfile with the bundled model baked in (/opt/tinypose/...).
#   docker build -f docker/Dockerfile -t <registry>/tinypose:cpu . && docker push <registry>/tinypose:cpu
#   kubectl apply -k deploy/kubernetes/overlays/cpu
# Set newName below to the registry the cluster pulls from.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
images:
  - name: tinypose
    newName: tinypose
    newTag: cpu
patches:
  - path: deployment-cpu.yaml
