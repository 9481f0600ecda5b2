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


def test_readme_example_deck_is_valid(tmp_path):
    import shutil

    from sootdem_cli.deck.load import load_deck

    text = README.read_text()
    start = text.index('```toml\nmode = "restructure"') + len("```toml\n")
    deck = tmp_path / "example.toml"
    deck.write_text(text[start:text.index("```", start)])
    (tmp_path / "data").mkdir()
    shutil.copy(README.parent / "inputs/data/example_aggregate_150.txt", tmp_path / "data")
    loaded = load_deck(deck)
    assert loaded.mode == "restructure" and loaded.effects == ["contact", "neck", "vdw", "coating"]
