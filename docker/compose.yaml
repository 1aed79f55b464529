# The service with PostgreSQL, as a fleet runs it, from the repository root:
#   docker compose -f docker/compose.yaml up --build
# then create the first keys inside the service's container:
#   docker compose -f docker/compose.yaml exec api poleimage keys create --name admin --role admin
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: poleimage
      POSTGRES_PASSWORD: poleimage
      POSTGRES_DB: poleimage
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U poleimage -d poleimage"]
      interval: 5s
      retries: 10
  api:
    build: { context: .., dockerfile: docker/Dockerfile }
    environment:
      POLEIMAGE_DATABASE_URL: postgresql+psycopg://poleimage:poleimage@db:5432/poleimage
      POLEIMAGE_CONSOLE_SECRET: change-me-to-a-long-random-string
    ports: ["8000:8000"]
    volumes: [apidata:/var/lib/poleimage]
    depends_on:
      db: { condition: service_healthy }
    restart: unless-stopped
volumes:
  pgdata:
  apidata:
