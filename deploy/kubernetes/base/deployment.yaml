# The pose service: stateless replicas of `tinypose serve`, each with its own onnxruntime engine.
# Overlays set the image, the engine threads and the resources (overlays/cpu, overlays/jetson).
#
# Shutdown, in order: the pod is removed from the Service's endpoints and preStop sleeps 5 s so that the
# proxies stop routing to it; then SIGTERM: new work is answered 503 with Retry-After, /readyz says 503,
# the requests inside are answered (at most TINYPOSE_DRAIN_TIMEOUT_S), the listener closes, uvicorn waits
# up to 10 s more for open connections and the process exits. terminationGracePeriodSeconds covers the sum.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: tinypose
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: pose-service
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: tinypose
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: tinypose
        app.kubernetes.io/component: pose-service
    spec:
      terminationGracePeriodSeconds: 30
      # A Service named "tinypose" would otherwise inject TINYPOSE_PORT=tcp://<ip>:80 (a Docker-link
      # variable) into the environment, which the service would read as its own port setting.
      enableServiceLinks: false
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: tinypose
          image: tinypose
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            # Read by the image's entry point and by service/settings.py (prefix TINYPOSE_).
            - name: TINYPOSE_HOST
              value: "0.0.0.0"
            - name: TINYPOSE_PORT
              value: "8000"
            - name: TINYPOSE_API_KEY
              valueFrom:
                secretKeyRef:
                  name: tinypose-api-key
                  key: api-key
            - name: TINYPOSE_MAX_CONCURRENCY
              value: "1"
            - name: TINYPOSE_QUEUE_SIZE
              value: "16"
            - name: TINYPOSE_DRAIN_TIMEOUT_S
              value: "10"
          # The port opens only once the engine is loaded and warmed up; the startup probe holds the
          # liveness probe off until then.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # Multipart uploads above 1 MiB spool to a temporary file.
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
