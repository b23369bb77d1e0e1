"""The benchmarks write their own tables into docs/benchmarks.md (``bench/_docs.py``).

A real benchmark (``bench/render.py``, the fastest, on one texture) is run against a copy of the
page: its section gets what it printed on stderr, headed by the run's conditions, and nothing else
on the page changes. A page without the section is refused before anything is measured, with a
message and no traceback.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
WIRED = ("validate", "render", "perception", "accuracy", "pybullet_backend", "sweep")
"""The benchmarks that write their section; ``scenario`` has a section reserved without writing it yet."""

_spec = importlib.util.spec_from_file_location("bench_docs", ROOT / "bench" / "_docs.py")
bench_docs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_docs)


def page_with(*names: str) -> str:
    parts = ["# Benchmarks\n\nintro\n"]
    for name in names:
        parts.append(f"## {name}\n\nprose of {name}\n\n{bench_docs.begin_marker(name)}: written by bench/{name}.py -->\n"
                     f"old {name}\n{bench_docs.end_marker(name)}\n\nafter {name}\n")
    return "\n".join(parts)


def test_replacing_a_section_keeps_its_markers_and_everything_around_it():
    page = page_with("render", "validate")
    updated = bench_docs.replace_section(page, "render", "new table\nline 2")
    assert "new table\nline 2\n" + bench_docs.end_marker("render") in updated
    assert "old render" not in updated and "old validate" in updated
    assert updated.replace("new table\nline 2", "old render") == page


@pytest.mark.parametrize(("page", "reason"), [
    (page_with("validate"), "found 0 and 0"),
    (page_with("render", "render"), "found 2 and 2"),
    (page_with("render").replace(bench_docs.end_marker("render"), ""), "found 1 and 0"),
])
def test_a_page_without_one_well_formed_section_is_refused_with_the_reason(page, reason):
    with pytest.raises(bench_docs.SectionError, match=re.escape(reason)):
        bench_docs.replace_section(page, "render", "x")


def test_an_end_marker_before_the_begin_marker_is_refused():
    page = f"{bench_docs.end_marker('render')}\n{bench_docs.begin_marker('render')} -->\n"
    with pytest.raises(bench_docs.SectionError, match="before its begin"):
        bench_docs.replace_section(page, "render", "x")


def test_the_shipped_page_has_a_section_for_every_benchmark_and_the_scenario():
    page = (ROOT / "docs" / "benchmarks.md").read_text(encoding="utf-8")
    for name in (*WIRED, "scenario"):
        bench_docs.replace_section(page, name, "")  # raises if the markers are not there exactly once


@pytest.mark.parametrize("name", WIRED)
def test_every_wired_benchmark_writes_the_section_of_its_name(name):
    source = (ROOT / "bench" / f"{name}.py").read_text(encoding="utf-8")
    assert re.search(rf'BenchSection\(\s*"{name}",\s*"{name}\.py"', source), f"bench/{name}.py does not write its section"


def test_the_recorded_command_leaves_out_where_the_tables_went():
    assert bench_docs.command_line("render.py", ["--repeat", "2", "--docs", "/tmp/x.md", "--docs=/y"]) == "python bench/render.py --repeat 2"


def render_bench(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "bench" / "render.py"), "--repeat", "2", "--textures", "tissue", *args],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


def test_a_real_benchmark_run_replaces_only_its_own_section(tmp_path):
    docs = tmp_path / "benchmarks.md"
    page = page_with("validate", "render", "sweep")
    docs.write_text(page, encoding="utf-8")
    done = render_bench("--docs", str(docs))
    assert done.returncode == 0, done.stderr
    written = docs.read_text(encoding="utf-8")
    section = written.split(bench_docs.begin_marker("render"), 1)[1].split(bench_docs.end_marker("render"), 1)[0]
    assert "old render" not in section
    assert re.search(r"Run \d{4}-\d\d-\d\d \d\d:\d\d UTC, commit \S+.*: `python bench/render\.py --repeat 2 --textures tissue`, "
                     r"[\d.]+ s wall\. Python 3\.\d+", section)
    assert re.search(r"\d+ CPUs, load average [\d.]+ before and [\d.]+ after", section)
    printed_table = [line for line in done.stderr.splitlines() if line.startswith("| tissue |")]
    assert printed_table and printed_table[0] in section
    assert without_render_section(written) == without_render_section(page)


def without_render_section(page: str) -> str:
    """``page`` with the text between the render section's markers removed."""
    return re.sub(r"(render begin[^\n]*\n).*?(<!-- bench:render end)", r"\1\2", page, flags=re.DOTALL)


def test_no_docs_leaves_the_page_as_it_is(tmp_path):
    docs = tmp_path / "benchmarks.md"
    docs.write_text(page_with("render"), encoding="utf-8")
    done = render_bench("--docs", str(docs), "--no-docs")
    assert done.returncode == 0, done.stderr
    assert docs.read_text(encoding="utf-8") == page_with("render")


def test_a_page_without_the_section_stops_the_benchmark_before_it_measures(tmp_path):
    docs = tmp_path / "benchmarks.md"
    docs.write_text(page_with("validate"), encoding="utf-8")
    done = render_bench("--docs", str(docs))
    assert done.returncode != 0
    assert "section 'render'" in done.stderr and "--no-docs" in done.stderr
    assert "Traceback" not in done.stderr and "phantom stereo render" not in done.stderr
    assert docs.read_text(encoding="utf-8") == page_with("validate")
