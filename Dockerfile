# handsplice: one image for the API and the workers.
#   docker build -t handsplice .
#   docker run -p 8000:8000 handsplice        # all in one: embedded Redis + 2 workers
#   docker-compose up --scale worker=4        # Redis + API + 4 workers, see docker-compose.yml
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY handsplice handsplice
COPY api_schema api_schema
COPY lifecycle lifecycle
COPY service service
COPY worker worker
RUN python -m venv /opt/venv && /opt/venv/bin/pip install '.[fbx]'

FROM python:3.11-slim
# The X11/GL client libraries Blender's Python module (bpy, the fbx extra) links against; it runs headless.
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libsm6 libx11-6 libxext6 libxfixes3 \
        libxi6 libxkbcommon0 libxrender1 && rm -rf /var/lib/apt/lists/*
RUN useradd --create-home --uid 10001 handsplice && mkdir /data && chown handsplice /data
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    HANDSPLICE_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/home/handsplice/.cache/numba \
    MPLCONFIGDIR=/home/handsplice/.cache/matplotlib
USER handsplice
WORKDIR /home/handsplice
# Compile the numba kernels now, into the image's cache: workers start warm.
RUN python -c "from worker.main import warm_up; print(f'numba cache warmed in {warm_up():.1f} s')"
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=15s --timeout=5s --start-period=30s \
    CMD ["python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=3)"]
CMD ["handsplice", "serve", "--host", "0.0.0.0", "--port", "8000"]
