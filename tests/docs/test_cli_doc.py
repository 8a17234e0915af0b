"""docs/cli.md is what docs/gen_cli.py writes from the click commands now,
and it names every option of every command with its help."""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import click
import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "cli.md"
SCRIPT = ROOT / "docs" / "gen_cli.py"
REGENERATE = "docs/cli.md is out of date: run `.venv/bin/python docs/gen_cli.py` from the repository root"


def _gen_cli():
    spec = importlib.util.spec_from_file_location("_smofinder_docs_gen_cli", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _commands() -> dict[str, click.Command]:
    """Every command a user can run, found from the entry points (not from the script)."""
    from smofinder import cli

    out = {"smofinder": cli.main}
    out.update({f"smofinder {name}": command for name, command in cli.main.commands.items()})
    out["smofinder-query"] = cli.query_main
    return out


def _gen_cli_help_names(title: str, command: click.Command) -> list[str]:
    """The names of the command's help option, as ``--help`` sees them (``-h`` too where the settings say so)."""
    from smofinder import cli

    parent = None
    if title.startswith("smofinder "):
        parent = click.Context(cli.main, info_name="smofinder", **cli.main.context_settings)
    ctx = click.Context(command, info_name=title.rsplit(" ", 1)[-1], parent=parent, **command.context_settings)
    return command.get_help_option_names(ctx)


def _sections(text: str) -> dict[str, str]:
    """``## `title` `` heading -> the text up to the next such heading."""
    parts = re.split(r"(?m)^## `([^`]+)`\s*$", text)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts), 2)}


def _words(text: str) -> str:
    return " ".join(text.split())


def test_cli_doc_is_generated_from_the_commands():
    expected = _gen_cli().generate()
    actual = DOC.read_text(encoding="utf-8") if DOC.exists() else ""
    assert actual == expected, REGENERATE


def test_every_command_has_a_section():
    sections = _sections(DOC.read_text(encoding="utf-8"))
    missing = [title for title in _commands() if title not in sections]
    assert not missing, f"commands missing from docs/cli.md: {missing}; {REGENERATE}"


@pytest.mark.parametrize("title", list(_commands()))
def test_every_option_is_documented_with_its_help(title: str):
    command = _commands()[title]
    section = _sections(DOC.read_text(encoding="utf-8")).get(title)
    assert section is not None, f"no section for {title}; {REGENERATE}"
    bullets = [line for line in section.splitlines() if line.startswith("* `")]
    problems = []
    for param in command.params:
        if isinstance(param, click.Argument):
            if param.human_readable_name not in section:
                problems.append(f"argument {param.human_readable_name}")
            continue
        for opt in [*param.opts, *param.secondary_opts]:
            if not any(re.search(rf"[`\s/,]{re.escape(opt)}(?![\w-])", b) for b in bullets):
                problems.append(opt)
        if param.help and _words(param.help) not in _words(section):
            problems.append(f"help of {param.opts[0]}")
    help_opts = _gen_cli_help_names(title, command)
    problems += [opt for opt in help_opts if not any(opt in b for b in bullets)]
    assert not problems, f"{title}: not in docs/cli.md: {problems}; {REGENERATE}"


@pytest.mark.parametrize("title", list(_commands()))
def test_usage_line_and_help_text_are_there(title: str):
    command = _commands()[title]
    section = _sections(DOC.read_text(encoding="utf-8"))[title]
    name = title.rsplit(" ", 1)[-1]
    assert re.search(rf"(?m)^Usage: {re.escape(title)} ", section) or f"Usage: {title}" in section, \
        f"{title}: no usage line; {REGENERATE}"
    first_line = (command.help or "").strip().splitlines()[0]
    assert _words(first_line) in _words(section), f"{name}: help text missing; {REGENERATE}"
