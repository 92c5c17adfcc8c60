# Jetson (Orin, JetPack 6) nodes with the NVIDIA device plugin and the nvidia runtime class: the image of
# docker/Dockerfile.jetson (TensorRT and CUDA providers), one GPU per replica, the model from a volume.
#   docker buildx build --platform linux/arm64 -f docker/Dockerfile.jetson -t <registry>/tinypose:jetson --push .
#   (copy model.onnx onto the tinypose-models volume)
#   kubectl apply -k deploy/kubernetes/overlays/jetson
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
  - models-pvc.yaml
images:
  - name: tinypose
    newName: tinypose
    newTag: jetson
patches:
  - path: deployment-jetson.yaml
  - path: hpa-jetson.yaml
