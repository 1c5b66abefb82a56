"""README.md's test command and .ci/run must stay the same line (CI runs what the README promises)."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ci_runs_exactly_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    commands = [line for line in ci if line and not line.startswith(("#", "set ", "cd ", "export "))]
    assert len(commands) == 1, commands
    readme = (REPO / "README.md").read_text()
    assert f"```sh\n{commands[0]}\n```" in readme
    assert "pytest" in commands[0]
