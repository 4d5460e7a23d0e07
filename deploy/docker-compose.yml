# Three replicas behind nginx with session affinity: `docker compose -f deploy/docker-compose.yml up`
# (not run here: this machine has no container runtime; tests/deploy/test_replicas.py runs the
# same nginx.conf over three `sattn serve` processes instead)
services:
  sattn-0: &sattn
    build: ..
    environment: {SATTN_DEVICE: cpu, SATTN_REPLICA: sattn-0}
    restart: unless-stopped
    stop_grace_period: 15s
  sattn-1:
    <<: *sattn
    environment: {SATTN_DEVICE: cpu, SATTN_REPLICA: sattn-1}
  sattn-2:
    <<: *sattn
    environment: {SATTN_DEVICE: cpu, SATTN_REPLICA: sattn-2}
  router:
    image: nginx:1.27
    volumes: ["./nginx.conf:/etc/nginx/nginx.conf:ro"]
    ports: ["8000:8000", "50051:50051"]
    depends_on: [sattn-0, sattn-1, sattn-2]
