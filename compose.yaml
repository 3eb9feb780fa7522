# One command with Docker: `docker compose up --build`, then http://localhost:8080/
services:
  zsg:
    build: .
    image: zsg-serve:latest
    ports:
      - "8080:8080"
    environment:
      ZSG_LOG: info
      # ZSG_API_KEY: change-me   # require a bearer token on the inference routes
    read_only: true
    volumes:
      - zsg-data:/var/lib/zsg   # captured samples (the image serves; it does not fine-tune: README)
    stop_grace_period: 20s      # longer than ZSG_SHUTDOWN_TIMEOUT_S (10 s): requests in flight finish
    restart: unless-stopped
volumes:
  zsg-data:
