# One virtual IP in front of the replicas; only ready pods (/readyz 200) receive traffic.
apiVersion: v1
kind: Service
metadata:
  name: tinypose
  labels:
    app.kubernetes.io/name: tinypose
    app.kubernetes.io/component: pose-service
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: tinypose
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
