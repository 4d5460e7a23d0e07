# sattn on Kubernetes (deploy/README.md): replicas that keep their sessions in memory, behind an
# nginx router that sends every call of a session to one replica (consistent hashing on the
# session id the client proposes). The replicas are StatefulSets, so that each pod has a name of
# its own (sattn-0, sattn-1, ...: the router lists them one by one, and nginx places each on its
# hash ring by that name; one name for all of them would give them one place, and its pods
# would take a session's calls in turn) and keeps it when it is recreated.
# tests/deploy/test_manifests.py checks every object against the Kubernetes schema, that the
# router lists every pod the autoscaler may make, and that it routes as deploy/nginx.conf does.
apiVersion: v1
kind: ConfigMap
metadata:
  name: sattn-settings
data:
  SATTN_DEVICE: cpu
  SATTN_SESSION_TTL_S: "30"
  SATTN_MAX_SESSIONS: "1000"
  SATTN_GRACE_S: "10"
  SATTN_DRAIN_DELAY_S: "2"
  SATTN_LOG_FORMAT: json
  # torch's threads, as many as the pod's CPU request (torch's default is every core of the
  # node, whatever the request)
  SATTN_THREADS: "2"
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: sattn
  labels: {app: sattn, variant: cpu}
spec:
  # no replicas: the autoscaler owns the count (minReplicas 3); a count here would be set again
  # by every `kubectl apply`, deleting the pods (and sessions) the autoscaler had added
  serviceName: sattn-replicas  # each pod is sattn-N.sattn-replicas.<namespace>.svc...
  podManagementPolicy: Parallel  # pods start and stop together, not one after the other
  # variant: cpu, so that the autoscaler's CPU average (it reads this selector) leaves the GPU
  # pods out; the headless service and the disruption budget take both variants (app: sattn)
  selector:
    matchLabels: {app: sattn, variant: cpu}
  # (a rolling update replaces one pod at a time, the StatefulSet's default)
  template:
    metadata:
      labels: {app: sattn, variant: cpu}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      # preStop (10) + drain delay (2) + twice the grace (10) + 5, the server's own watchdog
      terminationGracePeriodSeconds: 40
      securityContext:  # the image's user, nobody (65534)
        runAsNonRoot: true
        runAsUser: 65534
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: sattn
          # the image built from this checkout (docker build -t sattn:0.1.0 .) and pushed where
          # the cluster pulls from (name it so: REGISTRY/sattn:0.1.0); a fixed tag, so that a
          # rollout and a rollback know what they run
          image: sattn:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - {name: http, containerPort: 8000}
            - {name: grpc, containerPort: 50051}
          envFrom:
            - configMapRef: {name: sattn-settings}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          env:
            - name: SATTN_REPLICA  # every answer names its pod
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          lifecycle:
            # the endpoints drop the pod while it still serves, and the router's resolver
            # (DNS's 5 s, then nginx's valid=5s) forgets its name; then SIGTERM drains it
            preStop:
              exec: {command: ["sleep", "10"]}
          readinessProbe:  # (the event loop may wait behind a model batch: 3 s, not 1)
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            timeoutSeconds: 3
          livenessProbe:  # a restart loses the pod's sessions: only for a server that is stuck
            httpGet: {path: /livez, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 60
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 4Gi}
---
# The GPU variant: the same server on one GPU (the image built with a CUDA torch base:
# docker build --build-arg BASE=...); scale it up instead of, or beside, the CPU one.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: sattn-gpu
  labels: {app: sattn, variant: gpu}
spec:
  # at most 4: the router lists sattn-gpu-0 to sattn-gpu-3. Scaled here, not with kubectl scale:
  # `kubectl apply` sets this count again
  replicas: 0
  serviceName: sattn-replicas
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app: sattn, variant: gpu}
  template:
    metadata:
      labels: {app: sattn, variant: gpu}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 40
      securityContext:  # the image's user, nobody (65534)
        runAsNonRoot: true
        runAsUser: 65534
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: sattn
          image: sattn:0.1.0-cuda  # docker build --build-arg BASE=... (the Dockerfile)
          imagePullPolicy: IfNotPresent
          ports:
            - {name: http, containerPort: 8000}
            - {name: grpc, containerPort: 50051}
          envFrom:
            - configMapRef: {name: sattn-settings}
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: [ALL]}
          env:
            - {name: SATTN_DEVICE, value: cuda}
            - name: SATTN_REPLICA
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          lifecycle:
            preStop:
              exec: {command: ["sleep", "10"]}
          readinessProbe:  # (the event loop may wait behind a model batch: 3 s, not 1)
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            timeoutSeconds: 3
          livenessProbe:
            httpGet: {path: /livez, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          startupProbe:  # CUDA's start and the warm-up: up to 5 min before liveness counts
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            timeoutSeconds: 3
            failureThreshold: 150
          resources:
            requests: {cpu: "4", memory: 8Gi}
            limits: {memory: 16Gi, nvidia.com/gpu: 1}
---
# Headless: the router resolves every ready replica's address and hashes sessions over them.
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
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: sattn
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: StatefulSet, name: sattn}
  minReplicas: 3
  maxReplicas: 12  # the router lists sattn-0 to sattn-11
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
  behavior:
    # scaling down moves sessions (their SDKs heal them elsewhere): slowly
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - {type: Pods, value: 1, periodSeconds: 120}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: sattn
spec:
  maxUnavailable: 1
  selector:
    matchLabels: {app: sattn}
---
# The router: deploy/nginx.conf's routing over every pod the replicas' StatefulSets may have, each
# by its own name (sattn-0 to sattn-11, the autoscaler's maxReplicas, and sattn-gpu-0 to
# sattn-gpu-3): nginx >= 1.27.3 resolves `server ... resolve` names as pods come and go, and a
# pod's name resolves only while it is ready. The image's entrypoint writes the template to
# /etc/nginx/nginx.conf with the router's namespace in place of ${POD_NAMESPACE} (nginx's own
# resolver does not search namespaces).
apiVersion: v1
kind: ConfigMap
metadata:
  name: sattn-router
data:
  nginx.conf.template: |
    worker_processes 2;
    worker_rlimit_nofile 65536;
    worker_shutdown_timeout 20s;
    events { worker_connections 16384; }
    http {
      resolver kube-dns.kube-system.svc.cluster.local valid=5s;
      map $http_x_request_id $sattn_request_id {
        ""      $request_id;
        default $http_x_request_id;
      }
      map $uri $sattn_session {
        ~^/v1/sessions/(?<sid>[A-Za-z0-9_-]+)  $sid;
        ~^/view/(?<vid>[A-Za-z0-9_-]+)         $vid;
        default                                $request_id;
      }
      upstream sattn_http {
        zone sattn_http 256k;
        hash $sattn_session consistent;
        server sattn-0.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-1.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-2.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-3.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-4.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-5.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-6.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-7.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-8.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-9.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-10.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-11.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-0.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-1.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-2.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-3.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:8000 resolve max_fails=3 fail_timeout=10s;
        keepalive 32;
        keepalive_timeout 60s;
      }
      map $request_method $sattn_create_method {
        POST    PUT;
        default $request_method;
      }
      map $request_method $sattn_create_uri {
        POST    /v1/sessions/$request_id;
        default /v1/sessions;
      }
      map $http_x_sattn_session $sattn_grpc_session {
        ""      $request_id;
        default $http_x_sattn_session;
      }
      upstream sattn_grpc {
        zone sattn_grpc 256k;
        hash $sattn_grpc_session consistent;
        server sattn-0.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-1.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-2.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-3.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-4.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-5.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-6.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-7.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-8.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-9.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-10.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-11.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-0.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-1.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-2.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        server sattn-gpu-3.sattn-replicas.${POD_NAMESPACE}.svc.cluster.local:50051 resolve max_fails=3 fail_timeout=10s;
        keepalive 32;
        keepalive_timeout 60s;
      }
      server {
        listen 8000;
        client_max_body_size 1m;
        error_page 413 = @too_large;
        error_page 502 503 = @unavailable;
        error_page 504 = @timeout;
        # a request nginx cannot parse, or one over its header or URI limits (these go to a
        # location by URI: a named one has no URI to go by when the request line is bad)
        error_page 400 494 /_sattn/400;
        error_page 414 /_sattn/414;
        error_page 501 /_sattn/501;
        error_page 505 /_sattn/505;
        location / {
          proxy_pass http://sattn_http;
          proxy_http_version 1.1;
          proxy_set_header Connection "";
          proxy_set_header X-Request-Id $sattn_request_id;
          proxy_set_header X-Forwarded-For $proxy_add_x_forwarded_for;
          proxy_next_upstream error timeout;
          proxy_connect_timeout 2s;
          proxy_read_timeout 1h;
        }
        location = /v1/sessions {
          proxy_pass http://sattn_http$sattn_create_uri$is_args$args;
          proxy_method $sattn_create_method;
          proxy_http_version 1.1;
          proxy_set_header Connection "";
          proxy_set_header X-Request-Id $sattn_request_id;
          proxy_set_header X-Forwarded-For $proxy_add_x_forwarded_for;
          proxy_next_upstream error timeout;
          proxy_connect_timeout 2s;
          proxy_read_timeout 1h;
        }
        location = /_sattn/400 {  # (the status stays the error's)
          internal;
          default_type application/problem+json;
          return 200 '{"type":"about:blank","title":"Bad Request","status":400,"detail":"request: not valid HTTP/1.1, or its headers over the proxy limit","code":"INVALID_ARGUMENT","field":null}';
        }
        location = /_sattn/414 {
          internal;
          default_type application/problem+json;
          return 200 '{"type":"about:blank","title":"URI Too Long","status":414,"detail":"request: its URI over the proxy limit","code":"INVALID_ARGUMENT","field":null}';
        }
        location = /_sattn/501 {
          internal;
          default_type application/problem+json;
          return 200 '{"type":"about:blank","title":"Not Implemented","status":501,"detail":"request: a transfer encoding the proxy does not take","code":"INVALID_ARGUMENT","field":null}';
        }
        location = /_sattn/505 {
          internal;
          default_type application/problem+json;
          return 200 '{"type":"about:blank","title":"HTTP Version Not Supported","status":505,"detail":"request: HTTP/1.0 or 1.1 only on this port","code":"INVALID_ARGUMENT","field":null}';
        }
        location @too_large {
          default_type application/problem+json;
          return 413 '{"type":"about:blank","title":"Request Entity Too Large","status":413,"detail":"body: over the proxy limit of 1 MiB","code":"RESOURCE_EXHAUSTED","field":"body"}';
        }
        location @unavailable {
          default_type application/problem+json;
          add_header Retry-After 1 always;
          return 503 '{"type":"about:blank","title":"Service Unavailable","status":503,"detail":"no replica answered the proxy","code":"UNAVAILABLE","field":null}';
        }
        location @timeout {
          default_type application/problem+json;
          return 504 '{"type":"about:blank","title":"Gateway Timeout","status":504,"detail":"the replica did not answer the proxy in time","code":"DEADLINE_EXCEEDED","field":null}';
        }
      }
      server {
        listen 50051 http2;
        client_max_body_size 0;
        client_body_timeout 120s;
        send_timeout 120s;
        keepalive_requests 1000000;
        location / {
          grpc_pass grpc://sattn_grpc;
          grpc_set_header x-request-id $sattn_request_id;
          # the key this call was hashed by: a session opened without an id takes it, so that its
          # later calls (x-sattn-session) come back here; a session call without it is refused
          grpc_set_header x-sattn-route $sattn_grpc_session;
          grpc_next_upstream error timeout;
          grpc_connect_timeout 2s;
          grpc_read_timeout 1h;
          grpc_send_timeout 120s;
        }
      }
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sattn-router
  labels: {app: sattn-router}
spec:
  replicas: 2
  selector:
    matchLabels: {app: sattn-router}
  template:
    metadata:
      labels: {app: sattn-router}
    spec:
      # nginx.conf's worker_shutdown_timeout (20 s) after the preStop pause (5 s)
      terminationGracePeriodSeconds: 30
      containers:
        - name: nginx
          image: nginx:1.27.4
          ports:
            - {name: http, containerPort: 8000}
            - {name: grpc, containerPort: 50051}
          env:
            - name: POD_NAMESPACE
              valueFrom: {fieldRef: {fieldPath: metadata.namespace}}
            - {name: NGINX_ENVSUBST_OUTPUT_DIR, value: /etc/nginx}  # templates/nginx.conf.template
            - {name: NGINX_ENVSUBST_FILTER, value: "^POD_NAMESPACE$"}  # and no other variable
          volumeMounts:
            - {name: config, mountPath: /etc/nginx/templates, readOnly: true}
          lifecycle:
            preStop:  # the Service drops the pod before nginx stops taking connections
              exec: {command: ["sleep", "5"]}
          readinessProbe:
            tcpSocket: {port: http}
            periodSeconds: 5
          livenessProbe:
            tcpSocket: {port: grpc}
            periodSeconds: 10
          resources:
            requests: {cpu: 500m, memory: 128Mi}
            limits: {memory: 512Mi}
      volumes:
        - name: config
          configMap: {name: sattn-router}
---
apiVersion: v1
kind: Service
metadata:
  name: sattn
spec:
  selector: {app: sattn-router}
  ports:
    - {name: http, port: 8000, targetPort: http}
    - {name: grpc, port: 50051, targetPort: grpc}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: sattn-router
spec:
  minAvailable: 1
  selector:
    matchLabels: {app: sattn-router}
