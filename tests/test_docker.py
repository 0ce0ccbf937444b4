"""docker/Dockerfile (CPU) and docker/Dockerfile.cuda, checked without a Docker daemon: every file they copy
or run exists in the build context (and .dockerignore keeps it), the make targets they run exist, and the
image's command is the README's test or run command."""
from __future__ import annotations

import fnmatch
import json
import re
import shlex
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCKERFILES = {"Dockerfile": ["make", "test"], "Dockerfile.cuda": ["make", "run", "ARGS=device=cuda"]}
# tracked top-level paths an image does not need
NOT_IN_IMAGE = {"docs", ".gitignore", ".dockerignore"}


def instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    lines, cur = [], ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cur += " " + line[:-1] if line.endswith("\\") else " " + line
        if not line.endswith("\\"):
            lines.append(cur.strip())
            cur = ""
    return [(ln.split(None, 1)[0].upper(), ln.split(None, 1)[1] if " " in ln else "") for ln in lines]


def ignored(rel: str) -> bool:
    pats = [p.strip() for p in (ROOT / ".dockerignore").read_text().splitlines() if p.strip() and not p.startswith("#")]
    return any(fnmatch.fnmatch(rel, p) or fnmatch.fnmatch(rel.split("/")[0], p) for p in pats)


def readme_commands() -> list[list[str]]:
    """The commands of the README's set-up block (``make run``, ``make test``)."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Set-up", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [shlex.split(line.split("#", 1)[0]) for line in block.splitlines() if line.split("#", 1)[0].strip()]


@pytest.mark.parametrize("name", sorted(DOCKERFILES))
def test_dockerfile_copies_and_runs_what_exists(name):
    path = ROOT / "docker" / name
    ins = instructions(path)
    copied = set()
    for op, args in ins:
        if op != "COPY":
            continue
        *sources, _dest = shlex.split(args)
        for src in sources:
            assert (ROOT / src).exists(), f"{name}: COPY {src}: no such file in the build context"
            assert not ignored(src), f"{name}: COPY {src}: excluded by .dockerignore"
            copied.add(src.rstrip("/").split("/")[0])
    tracked = set(subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True).stdout.split()) \
        if (ROOT / ".git").exists() else {p.name for p in ROOT.iterdir()}
    top = {t.split("/")[0] for t in tracked} - NOT_IN_IMAGE
    assert top <= copied, f"{name} leaves out {sorted(top - copied)}"
    runs = " ".join(args for op, args in ins if op == "RUN")
    for target in re.findall(r"(?:^|&&|;)\s*make (\S+)", runs):
        proc = subprocess.run(["make", "-n", "-C", str(ROOT), target, "VENV=.venv"], capture_output=True, text=True)
        assert "No rule to make target" not in proc.stderr, f"{name}: make {target}: {proc.stderr}"
    assert re.search(r"^torch==\S+$", (ROOT / "constraints.txt").read_text(), re.M), "the torch pin RUN reads"
    for f in re.findall(r"\b[\w.-]+\.(?:txt|toml|cfg)\b", runs):
        assert (ROOT / f).exists(), f"{name}: RUN uses {f}, which does not exist"
    doc = path.read_text()
    assert f"docker build -f docker/{name}" in doc and "docker run" in doc, f"{name}: build/run commands not documented"


@pytest.mark.parametrize("name", sorted(DOCKERFILES))
def test_image_command_is_the_readmes(name):
    ins = instructions(ROOT / "docker" / name)
    cmds = [json.loads(args) for op, args in ins if op == "CMD"]
    assert cmds == [DOCKERFILES[name]], f"{name}: CMD {cmds}"
    cmd = cmds[0]
    assert cmd[:2] in readme_commands(), f"{name}: CMD {cmd} is not the README's `make run` / `make test`"
    proc = subprocess.run(["make", "-n", "-C", str(ROOT), *cmd[1:]], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert ("-m pytest" if cmd[1] == "test" else "-m spacemarl.run") in proc.stdout, proc.stdout
    if len(cmd) > 2:
        assert "spacemarl.run device=cuda" in proc.stdout
