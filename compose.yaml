# One command with Docker: `docker compose up --build`, then http://localhost:8080/
services:
  zsg:
    build: .
    image: zsg-serve:latest
    ports:
      - "8080:8080"
    environment:
      ZSG_LOG: info
      # The grounding key (give it to robots and the ROS node) and the admin key (fine-tuning,
      # reloading, rolling back, writing captures: operators only), from the shell or a .env file
      # kept out of git. The container listens beyond loopback: without an admin key,
      # administration is off (403).
      ZSG_API_KEY: ${ZSG_API_KEY:-}
      ZSG_ADMIN_KEY: ${ZSG_ADMIN_KEY:-}
    read_only: true
    volumes:
      - zsg-data:/var/lib/zsg   # captured samples (the image serves; it does not fine-tune: README)
    stop_grace_period: 20s      # longer than ZSG_SHUTDOWN_TIMEOUT_S (10 s): requests in flight finish
    restart: unless-stopped
volumes:
  zsg-data:
