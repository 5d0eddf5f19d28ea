"""`ncd-bench report`: results pages (Markdown, self-contained HTML) from benchmark folders."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from ncd_bench import results_page
from ncd_bench.cli import main
from ncd_bench.provenance import cpu_model, git_revision
from ncd_bench.results_page import BEGIN_MARKER, END_MARKER, load_folder
from ncd_bench.runner import report_markdown


@pytest.fixture(scope="module")
def bench_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One smoke scene of `antipodal` with its videos, run through the CLI (so run.json records
    the command), written once for the module's tests."""
    out = tmp_path_factory.mktemp("report") / "smoke_run"
    argv = ["bench", "smoke", "--policy", "antipodal", "--scenes", "1", "--video", "1"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


def _records(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]


def _copy(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / folder.name
    shutil.copytree(folder, out)
    return out


def test_run_json_records_the_command_line(bench_folder: Path) -> None:
    [session] = json.loads((bench_folder / "run.json").read_text())["sessions"]
    assert session["command"] == (
        f"ncd-bench bench smoke --policy antipodal --scenes 1 --video 1 --out {bench_folder}"
    )


def test_markdown_page_has_the_tables_and_where_they_were_measured(
    bench_folder: Path, tmp_path: Path
) -> None:
    import mujoco
    import numpy as np
    import torch

    page = tmp_path / "results.md"
    assert main(["report", str(bench_folder), "--md", str(page)]) == 0
    text = page.read_text()
    manifest = json.loads((bench_folder / "run.json").read_text())
    [session] = manifest["sessions"]
    # the table is report.md's, headings moved under the folder's
    table = [line for line in report_markdown(load_folder(bench_folder).report).splitlines()]
    assert all(line in text for line in table if line.startswith("|"))
    assert "| antipodal |" in text and f"## `{bench_folder}`" in text
    assert "### smoke: real-robot protocol in simulation (dev split)" in text
    assert "task `smoke`, dev split" in text
    assert f"mujoco {mujoco.__version__}, torch {torch.__version__}, numpy {np.__version__}" in text
    assert f"CPU {cpu_model()}, {os.cpu_count()} cores" in text
    assert session["started"][:10] in text  # the date
    revision = git_revision()
    assert (f"git {revision[:12]}" if revision else "no git revision") in text
    assert f"command `{session['command']}`" in text
    assert text.count(BEGIN_MARKER) == text.count(END_MARKER) == 1
    assert f"`ncd-bench report {bench_folder} --md {page}`" in text


def test_regenerating_replaces_only_the_generated_part(bench_folder: Path, tmp_path: Path) -> None:
    page = tmp_path / "results.md"
    before = (
        "# Results\n\nHand-written intro.\n\n```bash\n# a comment, no heading\n```\n\n## Runs\n\n"
    )
    after = "\n## Older tables\n\nKept.\n"
    page.write_text(f"{before}{BEGIN_MARKER}\nstale table\n{END_MARKER}\n{after}")
    assert main(["report", str(bench_folder), "--md", str(page)]) == 0
    first = page.read_text()
    assert first.startswith(before) and first.endswith(after)
    assert "stale table" not in first and "| antipodal |" in first
    # each folder a section under the heading above the markers, its tables below that
    assert f"\n### `{bench_folder}`\n" in first and "\n#### smoke: real-robot protocol" in first
    assert main(["report", str(bench_folder), "--md", str(page)]) == 0
    assert page.read_text() == first  # the same runs give the same page


def test_a_page_without_markers_is_not_overwritten(
    bench_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    page = tmp_path / "notes.md"
    page.write_text("# My notes\n")
    assert main(["report", str(bench_folder), "--md", str(page)]) == 2
    assert "has no generated part" in capsys.readouterr().err
    assert page.read_text() == "# My notes\n"


def test_a_folder_without_report_json_is_named_and_nothing_is_written(
    bench_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    unfinished = _copy(bench_folder, tmp_path)
    (unfinished / "report.json").unlink()
    page = tmp_path / "results.md"
    assert main(["report", str(bench_folder), str(unfinished), "--md", str(page), "--html"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and f"{unfinished} has no report.json" in err
    assert not page.exists() and not (unfinished / "report.html").exists()


def test_report_needs_something_to_write(bench_folder: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["report", str(bench_folder)]) == 2
    assert "nothing to write" in capsys.readouterr().err


def test_a_folder_of_before_run_json_says_what_was_not_recorded(
    bench_folder: Path, tmp_path: Path
) -> None:
    old = _copy(bench_folder, tmp_path)
    (old / "run.json").unlink()
    lines = results_page.provenance_lines(load_folder(old))
    assert any("no run.json" in line and "not recorded" in line for line in lines)


def test_html_page_is_self_contained_with_strips_plots_and_videos(
    bench_folder: Path, tmp_path: Path
) -> None:
    folder = _copy(bench_folder, tmp_path)  # the page is written into the folder
    assert main(["report", str(folder), "--html"]) == 0
    page = (folder / "report.html").read_text()
    records = _records(folder)
    assert records and all(r["video"] for r in records)
    # one strip cell per attempt
    assert page.count('<td class="attempt') == len(records)
    # the table, as HTML
    assert re.search(r"<tr><td>antipodal</td><td>[\d.]+%</td>", page)
    # no external resources: images are data URIs, links only to the folder's own videos
    assert not re.search(r"""(src|href)=["'](https?:)?//""", page)
    assert "<script" not in page and "<link" not in page
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == ["rates.png", "scenes.png"]
    assert page.count('src="data:image/png;base64,') == len(pngs)
    for r in records:
        assert f'href="videos/{r["video"]}"' in page
    assert page.count('src="data:image/jpeg;base64,') == len(records)  # first frames
    assert html.escape(cpu_model(), quote=False) in page  # the provenance, as in the Markdown


def test_failures_are_grouped_by_reason(bench_folder: Path, tmp_path: Path) -> None:
    folder = _copy(bench_folder, tmp_path)
    base = _records(folder)[0]
    failed = [
        {**base, "attempt": 7, "success": False, "outcome": "slipped", "video": None,
         "reason": "the object was lost during the lift"},
        {**base, "attempt": 8, "success": False, "outcome": "slipped", "video": None,
         "reason": "the object was lost during the lift"},
        {**base, "attempt": 9, "success": False, "outcome": "no_grasp", "video": None,
         "reason": "the policy proposed no grasp"},
    ]  # fmt: skip
    with (folder / "results.jsonl").open("a") as f:
        f.writelines(json.dumps(r) + "\n" for r in failed)
    page = results_page.folder_html(load_folder(folder))
    slipped = page.index('id="failure-slipped"')
    assert slipped < page.index('id="failure-no_grasp"')  # the most frequent first
    assert "the object was lost during the lift (2: antipodal 2)" in page
    assert page.count('<td class="attempt') == len(_records(folder))


def test_markdown_to_html_renders_every_table_row() -> None:
    md = "# T\n\nSome **bold** and `code`.\n\n| a | b |\n|---|---|\n| 1 | 2 |\n| 3 | <4> |\n\n- x\n- y\n"
    out = results_page.markdown_to_html(md, heading_shift=1)
    assert "<h2>T</h2>" in out and "<strong>bold</strong>" in out and "<code>code</code>" in out
    assert out.count("<tr>") == 3 and "<th>a</th>" in out and "<td>&lt;4&gt;</td>" in out
    assert out.count("<li>") == 2


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)")
def test_the_html_page_opens_in_a_browser(bench_folder: Path, tmp_path: Path) -> None:
    folder = _copy(bench_folder, tmp_path)
    assert main(["report", str(folder), "--html"]) == 0
    done = subprocess.run(
        # --no-sandbox: chromium's sandbox refuses to start as root (containers, CI)
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom",
         (folder / "report.html").resolve().as_uri()],
        capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    dom = done.stdout
    assert "<td>antipodal</td>" in dom and "success rate" in dom
    assert dom.count('class="attempt') == len(_records(folder))
