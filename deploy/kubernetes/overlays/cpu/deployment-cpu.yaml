# One replica = 2 cores and one engine with 2 intra-op threads, the configuration the soak benchmark
# measured (README, Deployment): the bundled 256x320 engine stays at about 270 MiB resident under load.
# The thread count must match the CPU request: onnxruntime otherwise starts one thread per core of the
# node and the CPU limit throttles them. A larger engine needs more memory (a 640x512 one about 1.2 GiB).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: tinypose
spec:
  template:
    spec:
      containers:
        - name: tinypose
          env:
            - name: TINYPOSE_PROVIDERS
              value: CPUExecutionProvider
            - name: TINYPOSE_INTRA_OP_THREADS
              value: "2"
          resources:
            requests:
              cpu: "2"
              memory: 384Mi
            limits:
              cpu: "2"
              memory: 512Mi
