"""The README's headline table is generated from the committed benchmark records."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from duav.bench import headline as H  # noqa: N812


def _write(tmp: Path, rows: list[dict], record: dict) -> list[H.Row]:
    (tmp / "rec.json").write_text(json.dumps(record))
    return [H.Row.model_validate(r) for r in rows]


def test_rows_render_from_the_record(tmp_path: Path) -> None:
    rows = _write(tmp_path, [{"what": "transport", "record": "rec.json",
                              "values": {"r": "rows.1.ratio", "n": "rounds"},
                              "figure": "{r:.2f}x raw ({n} rounds)",
                              "command": "python -m duav.bench transport"}],
                  {"rounds": 3, "rows": [{"ratio": 9.0}, {"ratio": 1.2345}]})
    table = H.render_table(rows, tmp_path)
    assert "| transport | 1.23x raw (3 rounds) | `python -m duav.bench transport` → " in table
    readme = f"intro\n{H.START}\nold table\n{H.END}\nrest\n"
    new = H.splice(readme, table)
    assert new.startswith("intro\n") and new.endswith(f"{H.END}\nrest\n")
    assert "old table" not in new and H.splice(new, table) == new


@pytest.mark.parametrize(("row", "msg"), [
    ({"record": "missing.json"}, "does not exist"),
    ({"values": {"r": "rows.5.ratio"}}, "has no 'rows.5.ratio'"),
    ({"values": {"r": "nope"}}, "has no 'nope'"),
    ({"figure": "{undeclared}"}, "template"),
])
def test_a_row_that_cannot_be_traced_is_an_error(tmp_path: Path, row: dict, msg: str) -> None:
    base = {"what": "w", "record": "rec.json", "values": {"r": "rows.0.ratio"},
            "figure": "{r}", "command": "c"}
    rows = _write(tmp_path, [{**base, **row}], {"rows": [{"ratio": 1.0}]})
    with pytest.raises(H.HeadlineError, match=msg):
        H.render_table(rows, tmp_path)


def test_readme_without_markers_is_refused() -> None:
    with pytest.raises(H.HeadlineError, match="markers"):
        H.splice("no markers here", "|a|")


def test_the_readme_table_is_the_one_the_committed_records_give() -> None:
    # every README figure comes from a record: an edited figure or a missing record fails
    table = H.render_table(H.load_rows())
    readme = (H.REPO / "README.md").read_text()
    assert H.splice(readme, table) == readme, "run python -m duav.bench.headline"
