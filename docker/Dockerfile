# CPU image: docker build -f docker/Dockerfile -t spacemarl . && docker run --rm spacemarl make test
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends make gcc g++ && rm -rf /var/lib/apt/lists/*
WORKDIR /spacemarl
COPY . .
# The CPU wheel index keeps the image small (no CUDA build of torch).
RUN pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
 && pip install --no-cache-dir -c constraints.txt -e ".[dev]"
ENV WANDB_MODE=offline
CMD ["python", "-m", "spacemarl.run"]
