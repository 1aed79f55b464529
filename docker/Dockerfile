# The service image: the same set-up as the README's `make run` (scripts/setup.sh without the browser and
# the dev tools), on Debian with Python 3.11. Build from the repository root:
#   docker build -f docker/Dockerfile -t poleimage .
FROM python:3.11-slim-bookworm

# libusb-1.0-0: Open3D needs it; libgomp1: torch's and FAISS's OpenMP. Debian's own versions (bookworm's
# security updates), not pinned: a pinned version disappears from the mirror when it is superseded.
# hadolint ignore=DL3008
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/poleimage --create-home poleimage

WORKDIR /srv/poleimage
# torch first, pinned exactly, from the CPU wheel index: a looser pin pulls a multi-GB CUDA build.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md alembic.ini ./
COPY poleimage ./poleimage
COPY app ./app
COPY harness ./harness
COPY migrations ./migrations
RUN pip install --no-cache-dir .

# The service runs as a user of its own (uid 10001); its data (the SQLite file when no PostgreSQL URL is
# given) in a volume.
USER 10001
ENV POLEIMAGE_DATA_DIR=/var/lib/poleimage
VOLUME /var/lib/poleimage
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s \
    CMD ["python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
CMD ["poleimage", "serve", "--host", "0.0.0.0", "--port", "8000"]
