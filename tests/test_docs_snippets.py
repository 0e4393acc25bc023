"""Every code snippet of README.md and docs/*.md runs (or parses), so that a snippet that breaks fails CI.

Discovered when the tests are collected: one test per markdown file for its Python blocks, one for its shell lines.

**Python blocks** (```` ```python ````): the blocks of one file run in order in one namespace (a later block may use
what an earlier one defined), in a fresh interpreter per file (a snippet that works only because something else
imported a module first fails here, as it would for a reader), in a temporary folder that links the repository's
top-level entries (so that ``configs/...`` or ``tests/data/...`` resolve and outputs such as ``runs/`` land in the
temporary folder). An HTML comment right before a block (invisible on GitHub) adapts it for the test, the block's
text staying what a reader runs:

- ``<!-- doc-test: replace {"model.learn(100_000": "model.learn(2_000"} -->``: exact substitutions (JSON), each
  of which must occur in the block (so that they cannot rot): smaller budgets;
- ``<!-- doc-test: setup` `` then code lines, then ``-->``: hidden code run before the block (names a fragment
  needs, such as an ``env``);
- ``<!-- doc-test: skip <reason> -->``: not run (a signature listing, not a program); the reason is required.

Several comments may precede one block (applied in order).

**Shell blocks** (```` ```bash ````, ``sh``, ``shell``, ``console`` and untagged blocks; in a block with ``$``
prompts only the prompted lines) and inline code spans starting with ``sb3-rtw ``: each command, after leading
``VAR=value``, ``env``, ``taskset -c N``, ``time`` and ``timeout N``, is checked as far as it can be without running
it: ``sb3-rtw ...`` / ``python -m sb3_rtw ...`` are parsed by the real ``sb3-rtw`` argument parser (and a
``--config`` file of the repository is checked against the config schema); ``python path/to/script.py`` needs the
script; ``python -m module`` needs the module; ``make target`` needs the Makefile target. Other commands (``pip``,
``tensorboard``, tool output, ...) are not checked. ``yaml`` blocks must parse.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import importlib.util
import io
import json
import os
import re
import shlex
import subprocess
import sys

import pytest

ROOT = os.path.normpath(os.path.join(os.path.dirname(__file__), ".."))
DOCS = [
    os.path.relpath(p, ROOT) for p in [os.path.join(ROOT, "README.md"), *sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))]
]
SHELL_INFOS = {"", "bash", "sh", "shell", "console", "zsh"}
FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})\s*([^`\s]*)[^`]*$")
DIRECTIVE = re.compile(r"<!--\s*doc-test:\s*(.*?)\s*-->", re.S)
PREFIXES = {"env", "time", "nice"}


@dataclasses.dataclass
class Block:
    path: str
    line: int  # 1-based line of the block's first code line
    info: str
    code: str
    directives: list[str]


def parse_blocks(path: str) -> list[Block]:
    """The fenced blocks of a markdown file, with the ``doc-test`` comment that precedes each (if any)."""
    with open(os.path.join(ROOT, path)) as f:
        text = f.read()
    lines = text.split("\n")
    blocks, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, info, start = m.group(2), m.group(3).lower(), i
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            j += 1
        indent = len(m.group(1))
        code = "\n".join(line[indent:] if line[:indent].strip() == "" else line for line in lines[i + 1 : j])
        before = "\n".join(lines[:start]).rstrip()
        directives: list[str] = []
        while before.endswith("-->"):  # the doc-test comments right before the block, in order
            found = list(DIRECTIVE.finditer(before))
            if not found or found[-1].end() != len(before):
                break
            directives.insert(0, found[-1].group(1))
            before = before[: found[-1].start()].rstrip()
        blocks.append(Block(path, start + 2, info, code, directives))
        i = j + 1
    return blocks


def _adapt(block: Block) -> tuple[str, str] | None:
    """``(setup, code)`` of a Python block after its directives, or None to skip it."""
    code, setup = block.code, ""
    where = f"{block.path}:{block.line}"
    for directive in block.directives:
        if directive.startswith("skip"):
            assert directive[4:].strip(), f"{where}: 'doc-test: skip' needs a reason"
            return None
        if directive.startswith("replace"):
            mapping = json.loads(directive[len("replace") :])
            for old, new in mapping.items():
                assert old in code, f"{where}: the doc-test replacement {old!r} no longer occurs in the block"
                code = code.replace(old, new)
        elif directive.startswith("setup"):
            setup += directive[len("setup") :].strip("\n") + "\n"
        else:
            raise AssertionError(f"{where}: unknown doc-test directive {directive!r} (replace, setup or skip)")
    return setup, code


@pytest.fixture
def doc_folder(tmp_path, monkeypatch):
    """A temporary working folder that links the repository's top-level entries."""
    for name in os.listdir(ROOT):
        if name in ("runs", ".git") or name.startswith(".pytest"):
            continue
        os.symlink(os.path.join(ROOT, name), tmp_path / name)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    return tmp_path


def _python_files() -> list[str]:
    return [p for p in DOCS if any(b.info in ("python", "py", "python3") for b in parse_blocks(p))]


#: runs the Python blocks of one markdown file in order, in one namespace, in a fresh interpreter (as a reader does: no
#: module imported by another test, or by an earlier file, can make a snippet pass that fails on its own)
RUNNER = """
import contextlib, io, json, sys, traceback
import matplotlib
matplotlib.use("Agg")
namespace = {"__name__": "__doc_snippet__"}
for where, setup, code in json.load(open(sys.argv[1])):
    try:
        if setup:
            exec(compile(setup, where + " (doc-test setup)", "exec"), namespace)
        with contextlib.redirect_stdout(io.StringIO()):
            exec(compile(code, where, "exec"), namespace)
    except BaseException:
        print("the snippet at " + where + " failed:\\n" + traceback.format_exc(limit=-8), file=sys.stderr)
        sys.exit(1)
"""


@pytest.mark.parametrize("path", _python_files())
def test_python_snippets_run(path, doc_folder):
    blocks = []
    for block in parse_blocks(path):
        if block.info not in ("python", "py", "python3"):
            continue
        adapted = _adapt(block)
        if adapted is not None:
            blocks.append((f"{block.path}:{block.line}", *adapted))
    (doc_folder / "_blocks.json").write_text(json.dumps(blocks))
    (doc_folder / "_run_blocks.py").write_text(RUNNER)
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "_run_blocks.py", "_blocks.json"], cwd=doc_folder, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    if proc.returncode != 0:
        pytest.fail(proc.stderr[-6000:] or f"exit status {proc.returncode}", pytrace=False)


# ------------------------------------------------------------------------------------------------ shell lines
def _logical_lines(code: str) -> list[str]:
    lines, current = [], ""
    raw = code.split("\n")
    prompted = any(line.lstrip().startswith("$ ") for line in raw)
    for line in raw:
        stripped = line.strip()
        if prompted:
            if not stripped.startswith("$ ") and not current:
                continue
            stripped = stripped[2:] if stripped.startswith("$ ") else stripped
        current += stripped
        if current.endswith("\\"):
            current = current[:-1] + " "
            continue
        if current and not current.startswith("#"):
            lines.append(current)
        current = ""
    return lines


def _commands(line: str) -> list[list[str]]:
    try:
        words = shlex.split(line, comments=True)
    except ValueError:
        return []
    commands, current = [], []
    for word in words:
        if word in ("&&", "||", ";", "|"):
            commands.append(current)
            current = []
        else:
            current.append(word)
    commands.append(current)
    out = []
    for words in commands:
        while words and (re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", words[0]) or words[0] in PREFIXES):
            words = words[1:]
        while words and words[0] in ("taskset", "timeout"):
            words = words[3:] if words[0] == "taskset" and words[1:2] == ["-c"] else words[2:]
        if words:
            out.append(words)
    return out


def _is_python(word: str) -> bool:
    return re.fullmatch(r"(\S*/)?python(3(\.\d+)?)?", word) is not None


def check_command(words: list[str]) -> str | None:
    """Why a documented command is wrong (None if it checks out or is not checked)."""
    from sb3_rtw.cli import build_parser

    argv = None
    if os.path.basename(words[0]) == "sb3-rtw":
        argv = words[1:]
    elif _is_python(words[0]) and words[1:3] == ["-m", "sb3_rtw"]:
        argv = words[3:]
    if argv is not None:
        try:
            with contextlib.redirect_stderr(io.StringIO()) as err:
                args = build_parser().parse_args(argv)
        except SystemExit:
            return f"sb3-rtw rejects {' '.join(argv)!r}: {err.getvalue().strip().splitlines()[-1]}"
        config = getattr(args, "config", None)
        if config and os.path.exists(os.path.join(ROOT, config)):
            from sb3_rtw.experiments.config import ConfigError, load_train_config

            try:
                load_train_config(os.path.join(ROOT, config), recipe=getattr(args, "recipe", None))
            except ConfigError as error:
                return f"its config does not check out: {error}"
        return None
    if _is_python(words[0]) and len(words) > 1:
        if words[1] == "-m" and len(words) > 2:
            if words[2] in ("venv", "pip", "pytest"):
                return None
            return None if importlib.util.find_spec(words[2]) is not None else f"no module {words[2]!r}"
        if words[1].endswith(".py"):
            return None if os.path.exists(os.path.join(ROOT, words[1])) else f"no script {words[1]!r}"
        return None
    if words[0] == "make" and len(words) > 1:
        with open(os.path.join(ROOT, "Makefile")) as f:
            targets = set(re.findall(r"^([A-Za-z0-9_.-]+):", f.read(), re.M))
        missing = [t for t in words[1:] if "=" not in t and not t.startswith("-") and t not in targets]
        return f"no Makefile target {missing}" if missing else None
    return None


def check_span(span: str) -> str | None:
    """An inline ``sb3-rtw ...`` span of prose may use usage notation (``NAME``, ``a|b``, ``[--quick]``): only its
    sub-command and its option names are checked."""
    from sb3_rtw.cli import build_parser

    words = span.replace("[", " ").replace("]", " ").split()[1:]
    if not words:
        return None
    subparsers = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    if words[0] not in subparsers.choices:
        return f"no sub-command {words[0]!r} (known: {', '.join(subparsers.choices)})"
    options = set(subparsers.choices[words[0]]._option_string_actions)
    unknown = [w.split("=")[0] for w in words[1:] if w.startswith("-") and w.split("=")[0] not in options]
    return f"sb3-rtw {words[0]} has no option {unknown}" if unknown else None


@pytest.mark.parametrize("path", DOCS)
def test_shell_lines_and_cli_spans_check_out(path):
    import yaml

    problems = []
    for block in parse_blocks(path):
        where = f"{block.path}:{block.line}"
        if block.info in ("yaml", "yml"):
            try:
                yaml.safe_load(block.code)
            except yaml.YAMLError as error:
                problems.append(f"{where}: not valid YAML: {error}")
        if block.info not in SHELL_INFOS:
            continue
        for line in _logical_lines(block.code):
            for words in _commands(line):
                why = check_command(words)
                if why:
                    problems.append(f"{where}: {' '.join(words)}: {why}")
    with open(os.path.join(ROOT, path)) as f:
        text = re.sub(r"^(\s*)(`{3,}|~{3,}).*?^\1\2", "", f.read(), flags=re.S | re.M)
    for span in re.findall(r"`(sb3-rtw [^`]+)`", text):
        why = check_span(span)
        if why:
            problems.append(f"{path}: `{span}`: {why}")
    assert not problems, "\n".join(problems)


def test_the_harness_sees_the_blocks():
    blocks = parse_blocks("docs/grpo.md")
    assert any(b.info == "python" and "make_vec_env" in b.code for b in blocks)
    assert check_command(["sb3-rtw", "demo", "--quick"]) is None
    assert "rejects" in check_command(["sb3-rtw", "demo", "--quik"])
    assert "no Makefile target" in check_command(["make", "demoo"])
    assert check_span("sb3-rtw demo [--quick] --planner gaussian|token") is None
    assert "no option" in check_span("sb3-rtw eval MODEL.zip --suit navtest")
    assert "no script" in check_command([".venv/bin/python", "examples/missing.py"])
    assert _commands("OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/bench_env.py") == [
        [".venv/bin/python", "benchmarks/bench_env.py"]
    ]
    assert sys.executable


def test_readme_quick_start_starts_from_sft_prints_progress_and_says_what_it_reaches():
    """The first snippet a user runs: SFT before Run -> Walk, progress bars, a whole-update budget, and the README
    states its measured navtest PDMS against the constant-velocity row (issue 12, item 9)."""
    with open(os.path.join(ROOT, "README.md")) as f:
        text = f.read()
    section = text[text.index("## Quick start") :]
    section = section[: section.index("\n## ", 4)]
    (quick_start, *_) = [b for b in parse_blocks("README.md") if b.info == "python" and b.code in section]
    code = quick_start.code
    assert code.index("behaviour_cloning(") < code.index(".learn("), "the quick start must start Run-then-Walk from SFT"
    assert code.count("progress_bar=True") >= 3 and "schedule_timesteps(" in code
    pdms = [float(x) for x in re.findall(r"PDMS (\d+\.\d)", section)]
    constant_velocity = float(re.search(r"(\d+\.\d) / \d+\.\d for the\s+constant-velocity", section).group(1))
    assert pdms and pdms[0] > constant_velocity
