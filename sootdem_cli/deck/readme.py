"""`python -m sootdem_cli.deck.readme`: rewrite the README's parameter table from the schema."""

from pathlib import Path

from sootdem_cli.deck.schema import render_markdown

BEGIN = "<!-- parameters:begin (generated: `sootdem params`; tests/test_readme.py keeps it in sync) -->"
END = "<!-- parameters:end -->"


def update(readme: Path) -> None:
    text = readme.read_text()
    table = render_markdown(None).strip()
    if BEGIN in text:
        head, rest = text.split(BEGIN, 1)
        tail = rest.split(END, 1)[1]
        text = f"{head}{BEGIN}\n{table}\n{END}{tail}"
    else:
        text = f"{text.rstrip()}\n\n## All parameters\n\n{BEGIN}\n{table}\n{END}\n"
    readme.write_text(text)


if __name__ == "__main__":
    update(Path(__file__).resolve().parents[2] / "README.md")
