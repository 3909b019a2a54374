"""The README is tested: its two commands come first, and it documents every command, option
and source that the CLI has."""

from __future__ import annotations

import re
from pathlib import Path

import typer
from typer.testing import CliRunner

from wisead_data.cli import app
from wisead_data.sources import source_names

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
runner = CliRunner()


def _code_blocks(text: str) -> list[str]:
    return re.findall(r"```(?:bash|python)?\n(.*?)```", text, flags=re.S)


def test_readme_starts_with_the_two_commands() -> None:
    first = _code_blocks(README)[0]
    assert [line.split("#")[0].strip() for line in first.splitlines()] == ["make demo", "make test"]


def test_makefile_and_ci_run_the_readme_commands() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^demo:.*\n\t\$\(BIN\)/wisead-data demo --out demo-corpus$", makefile, re.M)
    assert re.search(r"^test:.*\n\t\$\(BIN\)/python -m pytest$", makefile, re.M)
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def test_every_command_is_documented_and_has_help() -> None:
    group = typer.main.get_command(app)
    commands = sorted(group.commands)  # type: ignore[attr-defined]
    assert commands == ["build", "demo", "finalize", "query", "sources", "stats", "verify"]
    for name in commands:
        assert f"wisead-data {name}" in README
        result = runner.invoke(app, [name, "--help"])
        assert result.exit_code == 0
        assert group.commands[name].help  # type: ignore[attr-defined]


def test_every_build_option_is_documented() -> None:
    build = typer.main.get_command(app).commands["build"]  # type: ignore[attr-defined]
    options = [opt for p in build.params for opt in p.opts if opt.startswith("--")]
    for opt in options:
        if opt in ("--raw", "--out", "--help"):
            continue
        assert f"`{opt}" in README, f"README does not document {opt}"
    assert "`--resume` / `--overwrite`" in README


def test_every_source_is_in_the_readme() -> None:
    for name in source_names():
        assert f"| `{name}`" in README
        assert f"wisead-data build {name} " in README


def test_readme_sources_command_runs() -> None:
    result = runner.invoke(app, ["sources"])
    assert result.exit_code == 0
    assert [line for line in result.stdout.splitlines() if not line.startswith(" ")] == (
        source_names()
    )
