# The CPU image as a KServe custom predictor (serving.kserve.io/v1beta1, RawDeployment mode).
#   kubectl create secret generic tinypose-api-key --from-literal=api-key="$(openssl rand -hex 24)"
#   kubectl apply -f deploy/kserve/inferenceservice.yaml
#
# KServe's v2 (Open Inference Protocol) routes that the container serves itself, on port 8080:
#   GET /v2/health/live          -> livenessProbe and startupProbe below
#   GET /v2/health/ready         -> readinessProbe below (400 while the replica drains)
#   GET /v2, /v2/models/<model>, /v2/models/<model>/ready, /v2/models/<model>/versions/<version>
# <model> is the engine's name (GET /v1/model: model_name, e.g. tinydetr-pose-tiny), not this resource's.
# Poses come from POST /predict (an image and its intrinsics; openapi.yaml), which the ingress forwards to
# the predictor like any other path: there is no tensor-in /v2/models/<model>/infer route.
#
# RawDeployment runs a plain Deployment + HPA (no Knative); for Serverless mode remove the annotation and
# use scaleMetric: concurrency with scaleTarget: 4 (a replica's engine is saturated at 4 in flight).
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: tinypose
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: pose-service
  annotations:
    serving.kserve.io/deploymentMode: RawDeployment
    serving.kserve.io/enable-prometheus-scraping: "true"
    prometheus.kserve.io/port: "8080"
    prometheus.kserve.io/path: /metrics
spec:
  predictor:
    minReplicas: 2
    maxReplicas: 10
    scaleMetric: cpu
    scaleTarget: 70
    timeout: 30
    terminationGracePeriodSeconds: 30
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
      - name: kserve-container
        image: tinypose:cpu
        imagePullPolicy: IfNotPresent
        ports:
          - name: http1
            containerPort: 8080
            protocol: TCP
        env:
          - name: TINYPOSE_HOST
            value: "0.0.0.0"
          - name: TINYPOSE_PORT
            value: "8080"
          - name: TINYPOSE_PROVIDERS
            value: CPUExecutionProvider
          - name: TINYPOSE_INTRA_OP_THREADS
            value: "2"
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
        startupProbe:
          httpGet:
            path: /v2/health/live
            port: 8080
          periodSeconds: 2
          timeoutSeconds: 2
          failureThreshold: 60
        readinessProbe:
          httpGet:
            path: /v2/health/ready
            port: 8080
          periodSeconds: 5
          timeoutSeconds: 2
          failureThreshold: 2
        livenessProbe:
          httpGet:
            path: /v2/health/live
            port: 8080
          periodSeconds: 10
          timeoutSeconds: 3
          failureThreshold: 3
        lifecycle:
          preStop:
            exec:
              command: ["sleep", "5"]
        resources:
          requests:
            cpu: "2"
            memory: 384Mi
          limits:
            cpu: "2"
            memory: 512Mi
        securityContext:
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities:
            drop: ["ALL"]
        volumeMounts:
          - name: tmp
            mountPath: /tmp
    volumes:
      - name: tmp
        emptyDir:
          sizeLimit: 64Mi
