"""README.md: every Python block runs as written, in order, and every command it shows exists.

The blocks run in one fresh interpreter (a subprocess from the repository root), not in this test process:
tests/conftest.py turns on float64 and strict dtype promotion, which would hide what a newcomer's default
session (float32, standard promotion) does with the same code.
"""

import json
import os
import re
import shlex
import subprocess
import sys
from importlib.util import find_spec

import pytest
from _paths import ROOT

README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```[ \t]*$", re.M | re.S)

# Executes the blocks given as JSON on stdin in one namespace; names the failing block.
RUNNER = """
import json, sys, time, traceback
blocks = json.load(sys.stdin)
namespace = {"__name__": "__main__"}
for number, (line, code) in enumerate(blocks, start=1):
    start = time.perf_counter()
    try:
        exec(compile(code, f"README.md block {number} (line {line})", "exec"), namespace)
    except BaseException:
        print(f"README.md Python block {number} of {len(blocks)} (line {line}) failed:", file=sys.stderr)
        traceback.print_exc()
        sys.exit(1)
    print(f"block {number} ran ({time.perf_counter() - start:.1f} s)", flush=True)
"""


def readme() -> str:
    return README.read_text(encoding="utf-8")


def python_blocks(text: str) -> list[tuple[int, str]]:
    """The ```python fenced blocks, in order, with the README line of their first code line."""
    return [
        (text.count("\n", 0, match.start(2)) + 1, match.group(2))
        for match in FENCE.finditer(text)
        if match.group(1) == "python"
    ]


def commands(text: str) -> list[str]:
    """Shell commands the README shows: the lines of indented code blocks and the inline code spans that
    start with ``python`` or ``make`` (a span may wrap over two lines)."""
    prose = FENCE.sub("", text)
    found = [line.strip() for line in prose.splitlines() if line.startswith("    ") and line.strip()]
    found += [" ".join(span.split()) for span in re.findall(r"`([^`]+)`", prose)]
    return [c for c in found if c.startswith(("python ", "make "))]


def overrides_of(command: str) -> list[str] | None:
    """The Hydra overrides of an ``experiments/run.py`` command (or of ``make reproduce ARGS=...``), each
    sweep reduced to its first value and the launcher choice left out; None for other commands or
    commands with a placeholder such as ``<name>``."""
    if "<" in command:
        return None
    words = shlex.split(command, comments=True)
    if words[:2] == ["python", "experiments/run.py"]:
        args = words[2:]
    elif words[:2] == ["make", "reproduce"]:
        args = [a for w in words[2:] if w.startswith("ARGS=") for a in shlex.split(w[5:])]
    else:
        return None
    kept = []
    for arg in args:
        if arg == "-m" or arg.startswith(("hydra/", "hydra.")):
            continue
        key, _, value = arg.partition("=")
        if "," in value and not value.startswith(("[", "{")):
            arg = f"{key}={value.split(',')[0]}"  # a multirun sweep: compose one of its jobs
        elif value.startswith("glob(") and value.endswith(")"):  # a sweep over a group's files: the first
            choices = sorted((ROOT / "configs" / key).glob(f"{value[5:-1]}.yaml"))
            assert choices, f"{command!r}: no configs/{key}/ file matches {value}"
            arg = f"{key}={choices[0].stem}"
        kept.append(arg)
    return kept


def test_readme_has_python_blocks():
    assert len(python_blocks(readme())) >= 5


def test_every_python_block_runs_in_order_in_a_fresh_interpreter():
    blocks = python_blocks(readme())
    # None of this process's JAX settings (x64, strict promotion) reach the blocks; the run's compilation
    # cache and XLA flags do (tests/conftest.py), since they change how fast a block runs, not its result.
    keep = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "XLA_FLAGS")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_FLAGS")) or k in keep}
    env.update(
        MPLBACKEND="Agg",
        JAX_PLATFORMS="cpu",
    )
    process = subprocess.run(
        [sys.executable, "-c", RUNNER],
        input=json.dumps(blocks),
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert process.returncode == 0, f"{process.stderr[-6000:]}\n--- stdout ---\n{process.stdout[-2000:]}"
    assert f"block {len(blocks)} ran " in process.stdout


def test_no_references_to_issues_or_to_shared_folders():
    text = readme()
    assert "/shared" not in text  # nothing outside the repository (the development data folder)
    assert not re.search(r"\bissues?\b", text, re.I), re.search(r".{0,60}\bissues?\b.{0,60}", text, re.I)[0]


def test_every_script_it_shows_exists_and_experiments_have_one_entry_point():
    scripts = set()
    for command in commands(readme()):
        words = shlex.split(command, comments=True)
        if words[0] != "python":
            continue
        if words[1] == "-m":
            assert find_spec(words[2]) is not None, f"{command!r}: no module {words[2]}"
        else:
            assert (ROOT / words[1]).is_file(), f"{command!r}: no file {words[1]}"
            scripts.add(words[1])
    assert {s for s in scripts if s.startswith("experiments/")} == {"experiments/run.py"}
    mentioned = set(re.findall(r"python experiments/[\w./-]+", " ".join(readme().split())))
    assert mentioned == {"python experiments/run.py"}, mentioned


def test_every_experiment_it_names_has_a_config():
    names = set(re.findall(r"\bexperiment=(\w+)", readme()))
    assert names, "no experiment=NAME in the README"
    missing = sorted(n for n in names if not (ROOT / "configs" / "experiment" / f"{n}.yaml").is_file())
    assert not missing, f"experiment=NAME without configs/experiment/NAME.yaml: {missing}"


@pytest.fixture(scope="module")
def compose():
    from pdrjax.study import compose

    return compose


def test_every_entry_point_command_composes(compose):
    """Each experiments/run.py command's overrides are accepted by the strict configuration."""
    unique = {}
    for command in commands(readme()):
        overrides = overrides_of(command)
        if overrides is not None:
            unique.setdefault(tuple(overrides), command)
    assert len(unique) >= 10, unique
    for overrides, command in unique.items():
        try:
            compose(list(overrides))
        except Exception as error:
            pytest.fail(f"README command {command!r}: {type(error).__name__}: {error}")
