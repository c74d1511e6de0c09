"""Every ``decplm`` command the README and the docs show parses: ``decplm ... --help`` would accept it.

The commands come from the shell code blocks (```` ```bash ````, ``sh``, ``console`` or unlabelled) of
``README.md``, every Markdown file under ``docs/``, ``assets/policies/README.md`` and ``benchmarks/results/README.md``.
Line continuations are joined, comments dropped, and a line is split into its commands at ``&&``, ``||``, ``;`` and
``|``. A command is ``decplm ...``, ``python -m decplm ...`` or ``torchrun ... -m decplm ...``, after any leading
``NAME=value`` environment assignments. Each is parsed with :func:`decplm.cli.build_parser`, not run, so file names
and run directories in it need not exist; upper-case placeholders (``RUN``) are ordinary strings to the parser, and
``<placeholder>`` is read as one."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from decplm.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
SHELL_LANGUAGES = {"", "bash", "sh", "shell", "console", "zsh"}
OPERATORS = {"&&", "||", ";", "|", "&"}
ENV_ASSIGNMENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*=")


def documentation_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "assets" / "policies" / "README.md", ROOT / "benchmarks" / "results" / "README.md"]
    return [path for path in files if path.exists()] + sorted((ROOT / "docs").rglob("*.md"))


def shell_blocks(text: str) -> list[tuple[int, str]]:
    """``(first line number, body)`` of each fenced code block in a shell language (1-based line numbers)."""
    blocks, lines, index = [], text.splitlines(), 0
    while index < len(lines):
        fence = re.match(r"^\s*(`{3,}|~{3,})\s*([\w+-]*)", lines[index])
        if not fence:
            index += 1
            continue
        marker, language, start = fence.group(1), fence.group(2).lower(), index + 1
        index += 1
        while index < len(lines) and not lines[index].strip().startswith(marker):
            index += 1
        if language in SHELL_LANGUAGES:
            blocks.append((start + 1, "\n".join(lines[start:index])))
        index += 1
    return blocks


def decplm_commands(block: str, first_line: int = 1) -> list[tuple[int, list[str]]]:
    """``(line number, argv after decplm)`` of every decplm command in a shell code block."""
    commands, logical, line_number, start = [], "", first_line, first_line
    for raw in block.splitlines() + [""]:
        line = raw.removeprefix("$ ")
        if not logical:
            start = line_number
        if line.rstrip().endswith("\\"):
            logical += line.rstrip()[:-1] + " "
        else:
            logical += line
            commands.extend((start, argv) for argv in _commands_of_line(logical))
            logical = ""
        line_number += 1
    return commands


def _commands_of_line(line: str) -> list[list[str]]:
    line = re.sub(r"<[^<>\n]+>", "PLACEHOLDER", line)
    lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|")
    lexer.whitespace_split, lexer.commenters = True, "#"
    tokens, found, current = list(lexer), [], []
    for token in tokens + [";"]:
        if token in OPERATORS:
            argv = _decplm_argv(current)
            if argv is not None:
                found.append(argv)
            current = []
        else:
            current.append(token)
    return found


def _decplm_argv(tokens: list[str]) -> list[str] | None:
    while tokens and ENV_ASSIGNMENT.match(tokens[0]):
        tokens = tokens[1:]
    if tokens and Path(tokens[0]).name == "decplm":
        return tokens[1:]
    for index in range(len(tokens) - 1):
        if tokens[index] == "-m" and tokens[index + 1] == "decplm":
            return tokens[index + 2:]
    return None


def parse_error(argv: list[str]) -> str | None:
    """None if the CLI's parser accepts ``argv``, else what argparse said."""
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            build_parser().parse_args(argv)
    except SystemExit as exit_:
        if exit_.code not in (0, None):
            return stderr.getvalue().strip().splitlines()[-1] if stderr.getvalue().strip() else f"exit {exit_.code}"
    return None


def documented_commands() -> list[tuple[str, list[str]]]:
    found = []
    for path in documentation_files():
        for first_line, block in shell_blocks(path.read_text()):
            for line, argv in decplm_commands(block, first_line):
                found.append((f"{path.relative_to(ROOT)}:{line}", argv))
    return found


COMMANDS = documented_commands()


@pytest.mark.parametrize(("where", "argv"), COMMANDS, ids=[where for where, _ in COMMANDS])
def test_documented_command_parses(where, argv):
    error = parse_error(argv)
    assert error is None, f"{where}: decplm {shlex.join(argv)}\n  {error}"


def test_the_docs_show_commands_of_every_verb_and_the_readme_its_main_job():
    verbs = {argv[0] for _, argv in COMMANDS if argv}
    assert {"author", "train", "eval", "sweep", "export", "bench", "plot", "demo"} <= verbs, verbs
    readme = [argv for where, argv in COMMANDS if where.startswith("README.md:")]
    assert ["demo"] in readme and any(argv[:2] == ["train", "plm"] for argv in readme)


def test_extraction_joins_continuations_drops_comments_and_splits_chains():
    block = """# a comment line
DECPLM_PLM_CONFIG=c.json decplm train plm --robots 2 \\
    --device cuda --out runs/x  # trailing comment
python -m pip install -e . && decplm demo; echo done
torchrun --standalone --nproc_per_node=2 -m decplm train locomotion --distributed
$ decplm eval plm --policy <checkpoint> --payload box --json out.json
decplmx not-a-command"""
    assert decplm_commands(block, 10) == [
        (11, ["train", "plm", "--robots", "2", "--device", "cuda", "--out", "runs/x"]),
        (13, ["demo"]),
        (14, ["train", "locomotion", "--distributed"]),
        (15, ["eval", "plm", "--policy", "PLACEHOLDER", "--payload", "box", "--json", "out.json"]),
    ]
    text = "prose\n```bash\ndecplm demo\n```\n```python\ndecplm = 1\n```\n```\ndecplm sweep --out d\n```\n"
    assert shell_blocks(text) == [(3, "decplm demo"), (9, "decplm sweep --out d")]


def test_a_command_the_parser_refuses_is_caught():
    assert parse_error(["train", "plm", "--phase", "4"]) is not None
    assert parse_error(["eval", "plm", "--policy", "p.pt"]) is not None  # --payload and --json are required
    assert parse_error(["demo", "--no-such-flag"]) is not None
    assert parse_error(["demo", "--device", "cpu"]) is None
