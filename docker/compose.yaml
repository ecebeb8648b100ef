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
    deploy:
      replicas: 3
      resources:
        limits: {cpus: "1.0", memory: 512M}
    stop_grace_period: 40s
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 3
  proxy:
    image: nginx:1.27-alpine
    depends_on: [gdn]
    ports: ["8080:80"]
    volumes:
      - ./nginx.conf:/etc/nginx/conf.d/default.conf:ro
