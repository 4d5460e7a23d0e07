# Two replicas behind nginx with session affinity: `docker compose -f deploy/docker-compose.yml up`
services:
  sattn-0: &sattn
    build: ..
    environment: {SATTN_DEVICE: cpu}
    restart: unless-stopped
  sattn-1: *sattn
  router:
    image: nginx:1.27
    volumes: ["./nginx.conf:/etc/nginx/nginx.conf:ro"]
    ports: ["8000:8000", "50051:50051"]
    depends_on: [sattn-0, sattn-1]
