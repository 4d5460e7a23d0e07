# sattn: `docker build -t sattn:0.1.0 .` gives a CPU image that runs `sattn serve` (REST :8000, gRPC :50051).
# For CUDA, start from an image that has CUDA torch already, e.g.
#   docker build --build-arg BASE=pytorch/pytorch:2.5.1-cuda12.4-cudnn9-runtime -t sattn:0.1.0-cuda .
# and run it with `--gpus all -e SATTN_DEVICE=cuda`. (Not built in CI: the build machine has no
# registry access beyond PyPI.)
ARG BASE=python:3.11-slim
FROM ${BASE}

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# torch first, from the CPU index unless the base image brings its own (CUDA) build
RUN python -c "import torch" 2>/dev/null || pip install --index-url "${TORCH_INDEX}" "torch==2.13.0"

COPY clients/python clients/python
COPY pyproject.toml README.md ./
# pyproject.toml maps model/ and service/ into the one import package sattn
COPY model model
COPY service service
COPY sattn sattn
RUN pip install ./clients/python . && python -c "import sattn.service.server, sattn_client"

# nobody, by number: Kubernetes' runAsNonRoot can check a number, not a name
USER 65534:65534
EXPOSE 8000 50051
# /readyz on the port, TLS and keys the SATTN_* settings give (service/healthcheck.py)
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s \
  CMD ["python", "-m", "sattn.service.healthcheck"]
STOPSIGNAL SIGTERM
CMD ["sattn", "serve"]
