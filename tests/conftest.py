import os

# One torch thread per pytest-xdist worker (make test runs 2 workers on 2 cores): more threads than
# cores spin-wait in OpenMP and made the many small ops of the off-policy learners 5-10x slower.
# Tests that need several threads set them themselves; subprocesses inherit OMP_NUM_THREADS.
os.environ.setdefault("OMP_NUM_THREADS", "1")
import torch  # noqa: E402

torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))

os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("MPLBACKEND", "Agg")
