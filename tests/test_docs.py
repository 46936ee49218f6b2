"""The project's documentation: it stands alone, and what it shows runs."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_docs_and_tests_cite_nothing_outside_the_repository():
    for path in [*DOCS, *sorted((ROOT / "tests").rglob("*.py"))]:
        text = path.read_text()
        for outside in ("model" + ".md", "../" + "shared"):  # split, so that this file passes too
            assert outside not in text, f"{path.relative_to(ROOT)} cites {outside}"


def test_readme_python_example_runs_and_means_what_it_says():
    readme = (ROOT / "README.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", readme, re.S)
    scope = {}
    exec(code, scope)
    from forms.homogeneous import pressure_slope

    assert "pressure_slope(params, f=0.9)" in code
    assert float(pressure_slope(scope["params"], f=0.9)) < 0 < float(pressure_slope(scope["params"], f=0.3))


def test_readme_names_every_model_option_and_shows_mpirun_as_root():
    from bifurcation.cli import build_parser, load_commands

    readme = (ROOT / "README.md").read_text()
    parser = build_parser(load_commands())
    homogeneous = parser._subparsers._group_actions[0].choices["homogeneous"]
    model = next(group for group in homogeneous._action_groups if group.title.startswith("model"))
    for action in model._group_actions:
        assert f"`{action.option_strings[0]}" in readme, action.option_strings[0]
    assert re.search(r"mpirun --allow-run-as-root --oversubscribe -n \d \.venv/bin/granular-bif", readme)
    assert "gain nothing from MPI" in readme  # the 0D commands: say so
