"""docs/performance.md shows the benchmark CSVs: its generated table is what benchmarks/table.py makes of them."""

from benchmarks.table import PAGE, check, page_block, render


def test_the_performance_page_shows_the_newest_rows_of_the_csvs():
    assert check(PAGE), ("docs/performance.md is stale: run python -m benchmarks.table\n"
                         f"--- the page\n{page_block(PAGE)}\n--- from the CSVs\n{render()}")
