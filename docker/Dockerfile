# The service image: the same set-up as the README's `make run`, on Debian with Python 3.11.
FROM python:3.11-slim-bookworm
RUN apt-get update && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 make \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /srv/poleimage
# torch first, pinned exactly, from the CPU wheel index: a looser pin pulls a multi-GB CUDA build.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY poleimage ./poleimage
COPY app ./app
COPY migrations ./migrations
COPY alembic.ini ./
RUN pip install --no-cache-dir .
ENV POLEIMAGE_DATA_DIR=/var/lib/poleimage
VOLUME /var/lib/poleimage
EXPOSE 8000
CMD ["poleimage", "serve", "--host", "0.0.0.0", "--port", "8000"]
