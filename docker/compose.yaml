# N replicas of the service behind a reverse proxy (nginx, round robin, retries on 503).
#   docker compose -f docker/compose.yaml up --scale gdn=3
services:
  gdn:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: gdn:latest
    environment:
      GDN_WORKERS: "1"
      GDN_THREADS: "1"
      GDN_MAX_CONCURRENCY: "2"
      GDN_GRPC_PORT: "50051"
    # gRPC is not proxied by nginx (HTTP/1 round robin): each replica's 50051 on the compose
    # network, e.g. grpc://gdn:50051 from another service (DNS round robin over the replicas)
    expose: ["8000", "50051"]
    deploy:
      replicas: 3
      resources:
        limits: {cpus: "1.0", memory: 512M}
    stop_grace_period: 40s
    healthcheck:
      # ready over both protocols: REST's /readyz and gRPC's health (grpc.health.v1)
      test: ["CMD", "python3", "-c", "import urllib.request, grpc; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2); assert g.HealthStub(grpc.insecure_channel('127.0.0.1:50051')).Check(h.HealthCheckRequest(), timeout=2).status == h.HealthCheckResponse.SERVING"]
      interval: 10s
      timeout: 3s
      retries: 3
  proxy:
    image: nginx:1.27-alpine
    depends_on: [gdn]
    ports: ["8080:80"]
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
