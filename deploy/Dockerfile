# Production image: the WHEEL, not a source checkout (build context: the repository root).
#   docker build -f deploy/Dockerfile -t cellsvc:0.1.0 .
# Not built on the development machine (no container runtime there); see deploy/README.md.
FROM python:3.11-slim AS build
WORKDIR /src
COPY . .
RUN pip wheel --no-cache-dir -w /wheels .

FROM python:3.11-slim
RUN useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin cellsvc
COPY --from=build /wheels /wheels
# The wheel carries the Alembic scripts (cellsvc/_migrations): `cellsvc db upgrade` works.
RUN pip install --no-cache-dir /wheels/cellsvc-*.whl && rm -rf /wheels
ENV OPENBLAS_NUM_THREADS=1 PYTHONUNBUFFERED=1 CELLSVC_HOST=0.0.0.0 \
    NUMBA_CACHE_DIR=/opt/cellsvc/numba-cache
RUN mkdir -p /opt/cellsvc/numba-cache && chown 10001 /opt/cellsvc/numba-cache
USER 10001
# The planners' numba kernels compiled once into the image (~30 s here, not in the first
# job of every container). numba only uses a cache directory it can write: k8s pods with a
# read-only root copy it to an emptyDir first (deploy/k8s/worker.yaml).
RUN cellsvc warm-up
EXPOSE 8000
CMD ["cellsvc", "serve"]
