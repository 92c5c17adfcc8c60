# The exported engine (`tinypose export --target tensorrt`), as /models/model.onnx, read by every replica. ReadOnlyMany needs
# a storage class that offers it (NFS, CephFS, ...); on a single node a ReadWriteOnce class works too.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: tinypose-models
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: models
spec:
  accessModes:
    - ReadOnlyMany
  resources:
    requests:
      storage: 1Gi
