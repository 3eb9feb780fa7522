# Three replicas sharing one PostgreSQL, behind HAProxy, with Docker or podman:
#   ZSG_DB_PASSWORD="$(openssl rand -hex 16)" ZSG_ADMIN_KEY=... docker compose -f deploy/compose/fleet.yaml up --build
# then http://localhost:8080/ (README, "Several replicas"). A capture taught through any replica
# is known by all within a second; a fine-tuning job runs once for the fleet.
name: zsg-fleet
services:
  postgres:
    image: docker.io/library/postgres:16-bookworm
    environment:
      POSTGRES_USER: zsg
      POSTGRES_DB: zsg
      POSTGRES_PASSWORD: ${ZSG_DB_PASSWORD:?set ZSG_DB_PASSWORD (e.g. $(openssl rand -hex 16))}
    volumes:
      - zsg-postgres:/var/lib/postgresql/data   # captures, what they taught, the bundle registry
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "zsg", "-d", "zsg"]
      interval: 2s
      retries: 15
    restart: unless-stopped
  zsg:
    build: ../..
    image: zsg-serve:latest
    deploy:
      replicas: 3
    environment:
      ZSG_LOG: info
      ZSG_DATABASE_URL: postgres://zsg:${ZSG_DB_PASSWORD}@postgres:5432/zsg
      ZSG_API_KEY: ${ZSG_API_KEY:-}
      ZSG_ADMIN_KEY: ${ZSG_ADMIN_KEY:-}
    read_only: true
    tmpfs:
      # Jobs and the bundles fetched from the store (the store keeps what matters), writable by
      # the image's user.
      - /var/lib/zsg:uid=10001,gid=10001,mode=0700
    depends_on:
      postgres: {condition: service_healthy}
    stop_grace_period: 20s
    restart: unless-stopped
  balancer:
    image: docker.io/library/haproxy:2.8-bookworm
    volumes:
      - ./haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    ports:
      - "8080:8080"
    depends_on: [zsg]
    restart: unless-stopped
volumes:
  zsg-postgres:
