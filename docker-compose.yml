# The mpflow job service with its database and results in a named volume.
#   docker compose up --build -d
#   grpcurl -plaintext 127.0.0.1:50051 list
services:
  mpflow:
    build: .
    image: mpflow:latest
    command: ["serve"]
    environment:
      MPFLOW_LISTEN: "0.0.0.0:50051"
      MPFLOW_DATA_DIR: /data
      MPFLOW_WORKERS: "1"
      MPFLOW_QUEUE_LIMIT: "1000"
      # Set a token to require `authorization: Bearer TOKEN` on the API:
      # MPFLOW_TOKEN: change-me
    ports:
      - "127.0.0.1:50051:50051"
    volumes:
      - mpflow-data:/data
    healthcheck:
      test: ["CMD", "mpflow", "health", "--addr", "127.0.0.1:50051"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s
    stop_signal: SIGTERM
    stop_grace_period: 20s
    restart: unless-stopped

volumes:
  mpflow-data:
