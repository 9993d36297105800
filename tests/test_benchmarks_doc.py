"""docs/benchmarks.md: the table scripts rewrite only its generated part; the hand-written part stays."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tables(load_script):
    return load_script("tables")


def test_splicing_keeps_the_hand_written_text(tables):
    document = tables.splice_generated("# Hand-written\n\nmeasured by hand\n", "## Generated\n\nold table\n")
    assert document.startswith("# Hand-written\n\nmeasured by hand\n\n" + tables.GENERATED_BEGIN)
    document += "\n## After\n\nalso by hand\n"
    again = tables.splice_generated(document, "## Generated\n\nnew table\n")
    assert "new table" in again and "old table" not in again
    assert again.startswith("# Hand-written\n\nmeasured by hand\n") and again.endswith("## After\n\nalso by hand\n")
    assert tables.splice_generated(again, "## Generated\n\nnew table\n") == again


def test_the_generated_part_of_benchmarks_md_is_what_the_generator_writes(tables, tmp_path, monkeypatch):
    """A rerun of publish() on the stored sections changes nothing in docs/benchmarks.md (text included)."""
    docs = tmp_path / "docs"
    (docs / "benchmarks").mkdir(parents=True)
    for name in tables.SECTIONS:
        (docs / "benchmarks" / f"{name}.md").write_text((ROOT / "docs" / "benchmarks" / f"{name}.md").read_text())
    before = (ROOT / "docs" / "benchmarks.md").read_text()
    assert before.count(tables.GENERATED_BEGIN) == 1 and before.count(tables.GENERATED_END) == 1
    (docs / "benchmarks.md").write_text(before)
    monkeypatch.setattr(tables, "DOCS", docs)

    class Table:
        name, out = "torus", docs / "benchmarks"

    tables.publish(Table, (docs / "benchmarks" / "torus.md").read_text())
    assert (docs / "benchmarks.md").read_text() == before
