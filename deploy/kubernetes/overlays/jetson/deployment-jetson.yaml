# A GPU per replica. The first start on a device builds the TensorRT engine (minutes), so the startup
# probe allows 15 minutes, as the image's own healthcheck does. The engine cache is an emptyDir here: it
# is rebuilt when a pod is recreated; to keep it, mount a node-local directory owned by uid 10001 instead.
# Jetson memory is shared by CPU and GPU; size the memory below from `benchmarks/soak.py` run on the
# device with the engine it serves.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: tinypose
spec:
  replicas: 1
  template:
    spec:
      runtimeClassName: nvidia
      nodeSelector:
        kubernetes.io/arch: arm64
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: tinypose
          env:
            - name: TINYPOSE_MODEL_PATH
              value: /models/model.onnx
            - name: TINYPOSE_PROVIDERS
              value: TensorrtExecutionProvider,CUDAExecutionProvider,CPUExecutionProvider
          startupProbe:
            failureThreshold: 450
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 2Gi
              nvidia.com/gpu: 1
          volumeMounts:
            - name: models
              mountPath: /models
              readOnly: true
            - name: trt-cache
              mountPath: /cache
      volumes:
        - name: models
          persistentVolumeClaim:
            claimName: tinypose-models
            readOnly: true
        - name: trt-cache
          emptyDir:
            sizeLimit: 1Gi
