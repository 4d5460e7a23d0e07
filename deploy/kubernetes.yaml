# sattn on Kubernetes: a Deployment of replicas behind the nginx router of deploy/nginx.conf
# (sessions live in one replica's memory, so requests are routed by session id; a session lost
# to a restart is rebuilt by the client SDK from its last 8 steps).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sattn
  labels: {app: sattn}
spec:
  replicas: 2
  selector:
    matchLabels: {app: sattn}
  template:
    metadata:
      labels: {app: sattn}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 15
      containers:
        - name: sattn
          image: sattn:latest
          ports:
            - {name: http, containerPort: 8000}
            - {name: grpc, containerPort: 50051}
          env:
            - {name: SATTN_DEVICE, value: cpu}
            - {name: SATTN_SESSION_TTL_S, value: "30"}
            - {name: SATTN_MAX_SESSIONS, value: "1000"}
            - {name: SATTN_GRACE_S, value: "10"}
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 10
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 60
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 4Gi}
---
# Headless: nginx resolves every replica's address and hashes sessions over them.
apiVersion: v1
kind: Service
metadata:
  name: sattn-replicas
spec:
  clusterIP: None
  selector: {app: sattn}
  ports:
    - {name: http, port: 8000}
    - {name: grpc, port: 50051}
