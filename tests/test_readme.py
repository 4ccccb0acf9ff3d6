"""The README's two install-and-run commands are the ones CI runs, and its note on which torch
build they install is true (issue 31, item 7): a CPU build only where pip's configuration holds a
CPU wheel; elsewhere PyPI's default, and the CPU-only way is PyTorch's CPU wheel index, the one
docker/Dockerfile.cpu installs from. No package import."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _section(title: str) -> str:
    start = README.index(f"## {title}")
    end = README.find("\n## ", start + 1)
    return README[start:end if end >= 0 else None]


def _commands() -> list[str]:
    return re.findall(r"```bash\n(.*?)\n```", _section("Two commands, on a fresh machine"), flags=re.S)


def test_the_readme_has_two_commands_and_ci_runs_the_test_command_as_written():
    main, tests = _commands()  # exactly two
    ci = (ROOT / ".ci" / "run").read_text()
    ran = [line for line in ci.splitlines() if line.startswith("python3 -m venv")]
    assert ran == [tests + " || rc=$?"], "README's test command differs from the one .ci/run runs"
    prefix = "python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && "
    assert main == prefix + "pip install -e . && fleet-ray-train"
    assert tests == prefix + 'pip install -e ".[test]" && pytest -q'


def test_the_install_note_says_when_the_build_is_cpu_only_and_gives_the_cpu_index():
    note = _section("Two commands, on a fresh machine")
    dockerfile = (ROOT / "docker" / "Dockerfile.cpu").read_text()
    index = re.search(r"--index-url (\S+)", dockerfile).group(1)
    assert index == "https://download.pytorch.org/whl/cpu"
    version = re.search(r'"torch==([\d.]+)"', dockerfile).group(1)
    assert f"pip install torch=={version}" in _commands()[0]  # the image and the README pin the same torch
    alternative = re.search(r"`([^`]*--index-url[^`]*)`", note)
    assert alternative, "the note gives no command with a CPU wheel index"
    assert f"--index-url {index}" in alternative.group(1) and f"torch=={version}" in alternative.group(1)
    assert ". .venv/bin/activate" in alternative.group(1)  # into the environment the commands use
    text = " ".join(note.split())
    assert "keeps pip from pulling" not in text  # the old claim, true only where a CPU wheel is local
    assert "only where pip's configuration points at a folder or index that holds a CPU wheel" in text
    assert "CUDA build" in text
