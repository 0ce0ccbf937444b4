# CPU image: the repository, its .venv (CPU torch + the dev extras) and Java for the Orekit cross-check.
#   build (from the repository root):  docker build -f docker/Dockerfile -t spacemarl .
#   test suite (the image's command):  docker run --rm spacemarl
#   default experiment:                docker run --rm spacemarl make run
#   any run, outputs kept on the host: docker run --rm -v "$PWD/outputs:/spacemarl/outputs" spacemarl \
#                                        .venv/bin/python -m spacemarl.run budget=smoke
FROM python:3.11-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends make gcc g++ default-jre-headless \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /spacemarl
# torch from the CPU wheel index first (PyPI's Linux wheel is the CUDA build): the Makefile's
# install then finds torch==2.13.0 satisfied and adds the rest of constraints.txt.
COPY constraints.txt ./
RUN python -m venv .venv \
 && .venv/bin/pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu "torch==$(grep -E '^torch==' constraints.txt | cut -d= -f3)"
COPY pyproject.toml README.md LICENSE Makefile ./
COPY spacemarl ./spacemarl
COPY hydra_plugins ./hydra_plugins
COPY tests ./tests
COPY benchmarks ./benchmarks
COPY sweeps ./sweeps
COPY docker ./docker
COPY .ci ./.ci
RUN make .venv/.installed PYTHON=python3 && rm -rf /root/.cache/pip
ENV WANDB_MODE=offline MPLBACKEND=Agg RAY_USAGE_STATS_ENABLED=0
CMD ["make", "test"]
