"""README.md's two fresh-machine commands must stay true: CI runs exactly the test command it gives."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> dict[str, str]:
    text = (ROOT / "README.md").read_text()
    out = {}
    for label in ("Quick start", "Run the tests"):
        m = re.search(rf"### {label}\n+```(?:bash|sh)?\n(.+?)\n```", text, re.S)
        assert m, f"README.md has no '### {label}' code block"
        out[label] = m.group(1).strip()
    return out


def test_ci_runs_readme_test_command():
    cmd = _readme_commands()["Run the tests"]
    ci_lines = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert cmd in ci_lines, f".ci/run does not run README's test command {cmd!r}"


def test_readme_quickstart_scripts_exist():
    cmd = _readme_commands()["Quick start"]
    for script in re.findall(r"scripts/[\w.-]+", cmd):
        assert (ROOT / script).is_file(), script


def test_readme_lists_every_command_and_every_option_has_help():
    import typer.main

    from modp_bench.cli import app

    group = typer.main.get_command(app)
    text = (ROOT / "README.md").read_text()
    for name, cmd in group.commands.items():
        assert f"modp-bench {name}" in text, f"README.md does not list `modp-bench {name}`"
        for p in cmd.params:
            if p.param_type_name == "option" and p.name != "help":
                assert (p.help or "").strip(), f"`modp-bench {name} {p.opts[0]}` has no help text"


def test_help_shows_flags_as_flags():
    """No option, --help included, is shown as taking a value it does not take (typer's `<bool>`)."""
    import typer.main
    from typer.testing import CliRunner

    from modp_bench.cli import app

    names = [[], *([n] for n in typer.main.get_command(app).commands)]
    for name in names:
        r = CliRunner().invoke(app, [*name, "--help"], env={"COLUMNS": "200"})
        assert r.exit_code == 0 and "--help" in r.output, (name, r.output)
        assert "<bool>" not in r.output, (name, r.output)
