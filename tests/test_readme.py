"""The README's parameter table is generated from the schema (the single source of truth) and kept in sync."""

from pathlib import Path

from sootdem_cli.deck.readme import BEGIN, END
from sootdem_cli.deck.schema import render_markdown

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_parameter_table_matches_the_schema():
    text = README.read_text()
    assert BEGIN in text and END in text
    table = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert table == render_markdown(None).strip(), "regenerate with: python -m sootdem_cli.deck.readme"


def test_readme_starts_with_the_two_commands():
    head = README.read_text().split("\n\n")[1]
    assert "make run" in head and "make test" in head
