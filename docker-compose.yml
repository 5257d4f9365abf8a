# The mpflow job service.
#
# One server, its database (SQLite) and results in a named volume:
#   docker compose up --build -d
#   grpcurl -plaintext 127.0.0.1:50051 list
#
# A cluster: PostgreSQL holds the queue and the results, and any number of
# servers share it (each claims jobs under a lease; a job whose server dies
# goes back to the queue when its lease expires). Two servers by default,
# on host ports 50061 and up; more with --scale:
#   docker compose --profile cluster up --build -d
#   docker compose --profile cluster up -d --scale mpflow-node=4
#   grpcurl -plaintext 127.0.0.1:50061 list
# Any server answers for every job (submit to one, watch or fetch from another).

x-mpflow: &mpflow
  build: .
  image: mpflow:latest
  command: ["serve"]
  healthcheck:
    test: ["CMD", "mpflow", "health", "--addr", "127.0.0.1:50051"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 10s
  stop_signal: SIGTERM
  stop_grace_period: 20s
  restart: unless-stopped

services:
  mpflow:
    <<: *mpflow
    environment:
      MPFLOW_LISTEN: "0.0.0.0:50051"
      MPFLOW_DATA_DIR: /data
      MPFLOW_WORKERS: "1"
      MPFLOW_QUEUE_LIMIT: "1000"
      # Set a token to require `authorization: Bearer TOKEN` on the API:
      # MPFLOW_TOKEN: change-me
      # And serve TLS (mount the files, e.g. from a secret); the health check
      # then trusts the certificate (issued for "localhost" or the name given):
      # MPFLOW_TLS_CERT: /run/secrets/mpflow-cert.pem
      # MPFLOW_TLS_KEY: /run/secrets/mpflow-key.pem
      # MPFLOW_HEALTH_TLS_CA: /run/secrets/mpflow-cert.pem
      # MPFLOW_HEALTH_TLS_DOMAIN: localhost
    ports:
      - "127.0.0.1:50051:50051"
    volumes:
      - mpflow-data:/data

  postgres:
    profiles: ["cluster"]
    image: postgres:15
    environment:
      POSTGRES_USER: mpflow
      POSTGRES_PASSWORD: mpflow
      POSTGRES_DB: mpflow
    volumes:
      - mpflow-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "mpflow", "-d", "mpflow"]
      interval: 5s
      timeout: 5s
      retries: 10
    restart: unless-stopped

  # The servers of the cluster: two replicas; `--scale mpflow-node=N` for more.
  # Each server's id is its container's host name, so a container that
  # restarts re-queues the job it was running at once (the others' leases
  # are theirs).
  mpflow-node:
    <<: *mpflow
    profiles: ["cluster"]
    entrypoint: ["/bin/sh", "-c", "exec mpflow serve --server-id \"$$HOSTNAME\""]
    command: []
    deploy:
      replicas: 2
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      MPFLOW_LISTEN: "0.0.0.0:50051"
      MPFLOW_DATA_DIR: /data
      MPFLOW_DB: "postgres://mpflow:mpflow@postgres:5432/mpflow?sslmode=disable"
      MPFLOW_WORKERS: "1"
      MPFLOW_QUEUE_LIMIT: "1000"
      MPFLOW_LEASE_SECONDS: "10"
      # MPFLOW_TOKEN: change-me
    ports:
      - "127.0.0.1:50061-50069:50051"

volumes:
  mpflow-data:
  mpflow-pg:
