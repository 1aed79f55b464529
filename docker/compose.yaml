# The service with PostgreSQL, as a fleet runs it: `docker compose -f docker/compose.yaml up`.
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: poleimage
      POSTGRES_PASSWORD: poleimage
      POSTGRES_DB: poleimage
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U poleimage"]
      interval: 5s
      retries: 10
  api:
    build: { context: .., dockerfile: docker/Dockerfile }
    environment:
      POLEIMAGE_DATABASE_URL: postgresql+psycopg://poleimage:poleimage@db:5432/poleimage
    ports: ["8000:8000"]
    depends_on:
      db: { condition: service_healthy }
volumes:
  pgdata:
